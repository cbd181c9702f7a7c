"""The appliance: configuration, wiring and supervision, recorder, Modbus
server and the ``midspan`` command line."""

__version__ = "0.1.0"
