"""Accelerometers on I2C: the ADXL355 and the ADXL345 behind one interface.

``open_accelerometer("adxl355@0x1d", bus=1)`` opens the real ``/dev/i2c-1``
with smbus2; in the simulation, build the driver on a
:class:`drivers.sim.i2c_bus.SimI2CBus` with ``clock=bus.clock``.
"""
from __future__ import annotations

from .adxl345 import ADXL345
from .adxl355 import ADXL355
from .base import AccelConfig, AccelCounters, Accelerometer, AccelInfo, HostClock, SystemClock

PARTS = {"adxl355": ADXL355, "adxl345": ADXL345}


def parse_spec(spec: str) -> tuple[str, int | None]:
    """``"adxl355@0x1d"`` -> ("adxl355", 0x1D); ``"adxl345"`` -> ("adxl345", None)."""
    part, _, addr = spec.strip().lower().partition("@")
    if part not in PARTS:
        raise ValueError(f"accelerometer {spec!r}: part must be one of {', '.join(PARTS)}")
    if not addr:
        return part, None
    try:
        return part, int(addr, 0)
    except ValueError:
        raise ValueError(f"accelerometer {spec!r}: address {addr!r} is not a number like 0x1d") from None


def open_accelerometer(spec: str, bus: int, **kw) -> Accelerometer:
    """The real driver for ``spec`` on ``/dev/i2c-<bus>`` (the driver owns and closes the bus)."""
    from drivers.i2c import open_bus

    part, address = parse_spec(spec)
    cls = PARTS[part]
    handle = open_bus(bus)
    kw.setdefault("bus_name", f"/dev/i2c-{int(bus)}")
    if address is None:
        return cls(handle, owns_bus=True, **kw)
    return cls(handle, address, owns_bus=True, **kw)


__all__ = ["ADXL355", "ADXL345", "Accelerometer", "AccelConfig", "AccelCounters", "AccelInfo",
           "HostClock", "SystemClock", "PARTS", "parse_spec", "open_accelerometer"]
