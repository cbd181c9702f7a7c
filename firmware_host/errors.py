"""The errors a user can cause, from every package, caught by the CLI.

Each package has one root (``fusion`` and ``timesync`` know nothing of the
others); this module names them together so that the CLI prints a one-line
message for any of them and a traceback only for a real bug.
"""
from __future__ import annotations

import importlib


class MidspanError(Exception):
    """Root of the appliance's own errors (configuration, recording, Modbus)."""


class ConfigError(MidspanError):
    """A configuration key or value is wrong; the message names key, value and what is allowed."""


def _roots() -> tuple[type[BaseException], ...]:
    roots: list[type[BaseException]] = [MidspanError]
    for mod, name in (("fusion.errors", "FusionError"), ("drivers.errors", "DriverError"),
                      ("timesync.errors", "TimeSyncError")):
        try:
            roots.append(getattr(importlib.import_module(mod), name))
        except (ImportError, AttributeError):
            pass
    return tuple(roots)


USER_ERRORS = _roots()
