"""abs-sitl: a MAVLink software-in-the-loop anti-skid brake module for UAVs."""

__version__ = "0.1.0"
