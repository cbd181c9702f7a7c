"""Talking to hardware: the ADXL355/ADXL345 accelerometers over I2C, the GNSS
receiver over serial, the PPS and DRDY lines over GPIO.

Every driver hands out plain values (``drivers.types``), never a device
handle. ``drivers.sim`` holds the simulated twins behind the same interfaces.
"""
