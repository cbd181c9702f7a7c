"""Errors of the device drivers: each says which device, where and what."""


class DriverError(Exception):
    """Root of the drivers' errors."""


class DeviceNotFound(DriverError):
    """No device answered at the configured place, or it is not the part expected."""


class DeviceIOError(DriverError):
    """A transfer failed beyond the retry bound."""
