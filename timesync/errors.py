"""Errors of time synchronisation."""


class TimeSyncError(ValueError):
    """Values time sync cannot use."""
