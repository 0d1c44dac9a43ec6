"""The small clock interface every time-aware part of feelit uses.

Drivers stamp samples with ``clock.monotonic_ns()`` (host receive time) and the
probe waits with ``clock.sleep()``.  The real clock is :class:`MonotonicClock`;
``mock_hw`` provides a simulated clock with the same two methods so tests can run
faster than real time.
"""
from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "MonotonicClock", "wall_offset_ns", "real_time_factor", "clock_and_wall"]


@runtime_checkable
class Clock(Protocol):
    """Host time source: monotonic nanoseconds and a blocking sleep (seconds)."""

    def monotonic_ns(self) -> int: ...

    def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """The host's monotonic clock (``time.monotonic_ns``) and ``time.sleep``."""

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


def real_time_factor(clock: Clock) -> float | None:
    """Clock ns per real ns: 1 for :class:`MonotonicClock`, ``clock.factor`` for a clock that runs a
    fixed factor faster than real time (``mock_hw.clock.ScaledClock``), None for a clock unrelated
    to real time (a simulated clock). Backends use it to place an interface's receive stamp (wall
    clock, e.g. python-can's ``msg.timestamp``) on the driver's clock."""
    if isinstance(clock, MonotonicClock):
        return 1.0
    f = getattr(clock, "factor", None)
    return float(f) if isinstance(f, (int, float)) and f > 0 else None


def wall_offset_ns() -> int:
    """Offset to add to a host monotonic stamp to get UNIX wall-clock ns.

    Measured once per session (logged as metadata) so that monotonic receive
    stamps can be placed on the calendar without trusting the wall clock for
    intervals.
    """
    m0 = time.monotonic_ns()
    w = time.time_ns()
    m1 = time.monotonic_ns()
    return w - (m0 + m1) // 2


def clock_and_wall(clock: Clock) -> tuple[int, float]:
    """``clock.monotonic_ns()`` and the wall clock's ``time.time()`` (s) at one instant: the wall
    read between two clock reads no more than 50 us apart, retried up to 4 times (a thread preempted
    between two reads would shift every time placed with the pair). For moving a wall-clock stamp
    (an interface's receive time, a mock's due time) onto ``clock``."""
    a = clock.monotonic_ns()
    for _ in range(4):
        w = time.time()
        b = clock.monotonic_ns()
        if b - a < 50_000:
            return (a + b) // 2, w
        a = b
    return b, w
