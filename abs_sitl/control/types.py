"""What a brake controller sees and answers: the measurement and the command of one frame."""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Command", "Measurement", "CMD_SATURATED", "CMD_INTEGRAL_FROZEN"]

# Bits of Command.flags; the dialect's ABS_CMD_FLAGS mirror them.
CMD_SATURATED = 1
CMD_INTEGRAL_FROZEN = 2


class Measurement(NamedTuple):
    """One control frame's sensor data, as it crosses the wire (float32 values).

    runway_coeffs is the runway condition report: the Burckhardt c1..c4 of the
    surface the plant reports (eq. 7); runway_code is its ABS_RUNWAY code.
    """

    frame: int
    time_us: int
    speed_mps: float
    wheel_radps: float
    runway_code: int
    runway_coeffs: tuple[float, float, float, float]


class Command(NamedTuple):
    """The controller's answer to one frame.

    torque_nm is the commanded brake torque per main wheel, already held in
    [0, T_max]. The rest is the controller's view, for the logs: slip λ
    (unitless), slip_ref λ*(V), slip_ref_rate dλ*/dt (1/s), the ESO states
    x̂1 (unitless) and x̂2 (1/s), and the sliding surface s (unitless).
    """

    frame: int
    torque_nm: float
    slip: float
    slip_ref: float
    slip_ref_rate: float
    eso_x1: float
    eso_x2: float
    surface: float
    flags: int
