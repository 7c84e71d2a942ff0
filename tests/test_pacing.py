"""The pacer: absolute monotonic deadlines, no drift, overruns counted (with a fake clock)."""

from __future__ import annotations

import math

import pytest

from abs_sitl.sitl.pacing import Pacer


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_deadlines_are_absolute_and_scale_with_speedup():
    clock = FakeClock()
    p = Pacer(0.001, 2.0, clock)
    assert p.deadline(0) == pytest.approx(100.0)
    assert p.deadline(1000) == pytest.approx(100.5)  # 1 s of simulated time at 2x
    clock.now = 100.2
    assert p.time_left(1000) == pytest.approx(0.3)


def test_lateness_does_not_accumulate_into_drift():
    clock = FakeClock()
    p = Pacer(0.001, 1.0, clock)
    clock.now = 100.0 + 0.0105  # frame 10 starts 0.5 ms late
    p.started(10)
    assert p.worst_late_s == pytest.approx(0.0005)
    assert p.overruns == 0
    # Frame 11's deadline is still t0 + 11 ms: one late frame moves no later one.
    assert p.deadline(11) == pytest.approx(100.011)


def test_overrun_is_a_start_later_than_one_period():
    clock = FakeClock()
    p = Pacer(0.001, 1.0, clock)
    clock.now = 100.0 + 0.0053
    p.started(3)  # 2.3 ms late: an overrun
    clock.now = 100.0 + 0.0045
    p.started(4)  # 0.5 ms late: not one
    assert p.overruns == 1
    assert p.worst_late_s == pytest.approx(0.0023)


def test_unpaced_never_waits():
    p = Pacer(0.001, math.inf, FakeClock())
    assert p.time_left(10**6) == 0.0
    p.started(10**6)
    assert p.overruns == 0 and p.worst_late_s == 0.0
