"""The SITL: plant, ECU, injector and logger as separate MAVLink processes over UDP."""
