"""Thread plumbing shared by the wire-level force-torque mocks (:mod:`mock_hw.ft300`,
:mod:`mock_hw.rft`).

Each sensor mock runs two daemon threads: one answering the driver's requests (Modbus RTU
on a pty, RFT commands on a CAN transport) and one writing the measurement stream at the
sensor's output rate on a :class:`drivers.clock.Clock` (real or scaled time). Both mocks
start, stop, honour the ``silence`` and ``disconnect`` faults and pace the stream the same
way; :class:`StreamingSensorMock` holds that part once. What goes on the wire stays in
the subclasses.
"""
from __future__ import annotations

import threading
from typing import Callable, Sequence, TypeVar

_S = TypeVar("_S", bound="StreamingSensorMock")

from drivers.clock import Clock, MonotonicClock, clock_and_wall, real_time_factor

from .faults import Faults

__all__ = ["StreamingSensorMock"]

#: the stream thread re-checks its state at least this often (s) while it waits
_POLL_S = 0.05
#: a stream that fell behind its clock (this process was starved of CPU) sends the samples it owes
#: at once, as a real device that kept its rate would have, if it is at most this far behind (s of
#: the mock's clock); further behind, it skips ahead. A late sample carries the world's value at the
#: time it is sent (a hold over the stall): the count and the rate stay the device's
_MAX_LAG_S = 1.0


class StreamingSensorMock:
    """A request thread and a paced stream thread.

    Subclasses set :attr:`thread_names` (request thread, stream thread) and implement
    :meth:`_serve` (the request thread's loop; it should return once :meth:`_check_disconnect`
    is true or ``self._running`` is cleared), :meth:`_is_streaming`, :meth:`_stream_rate_hz`,
    :meth:`_send_sample` and :meth:`_close_link`. A request handler that switches the stream on
    calls ``self._wake.set()`` so the stream thread starts at once instead of within 50 ms.

    ``samples_sent`` counts the stream samples written; ``late_skipped`` counts the stream
    periods skipped because the mock fell more than ``_MAX_LAG_S`` (1 s) behind its clock;
    ``on_sample(t_ns, wrench)`` (optional) is called right after each sample is written,
    with the mock clock's time in ns (the benchmark uses it for latency).
    """

    thread_names: tuple[str, str] = ("sensor-mock-requests", "sensor-mock-stream")

    def __init__(self, clock: Clock | None = None, faults: Faults | None = None,
                 on_sample: Callable[[int, Sequence[float]], None] | None = None) -> None:
        self.clock = clock or MonotonicClock()
        self.faults = faults or Faults()
        self.on_sample = on_sample
        self.samples_sent = 0
        self.late_skipped = 0  #: stream periods skipped because the mock fell far behind
        #: wall-clock time (``time.time()``) the sample being sent was due; transports that stamp
        #: frames (``mock_hw.canpipe``) put it on them
        self.sample_due_wall_s: float | None = None
        self._running = threading.Event()
        self._wake = threading.Event()
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ the subclass's part
    def _serve(self) -> None:
        """The request thread: read the driver's requests and answer them."""
        raise NotImplementedError

    def _is_streaming(self) -> bool:
        """Whether the sensor is in its streaming state now."""
        raise NotImplementedError

    def _stream_rate_hz(self) -> float:
        """The stream rate (Hz of mock-clock time), read when a stream starts."""
        raise NotImplementedError

    def _send_sample(self) -> Sequence[float] | None:
        """Measure and write one stream sample; the wrench (N, Nm) written, or ``None`` when
        a fault dropped the whole sample (it is then not counted as sent)."""
        raise NotImplementedError

    def _close_link(self) -> None:
        """Close the port or bus (idempotent): the driver sees the link go away."""
        raise NotImplementedError

    # ------------------------------------------------------------------ lifecycle
    def start(self: _S) -> _S:
        self._running.set()
        for fn, name in zip((self._serve, self._stream), self.thread_names):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        self._running.clear()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._close_link()

    def __enter__(self: _S) -> _S:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def silence(self, seconds: float | None) -> None:
        """Send nothing for ``seconds`` of mock-clock time (``None``: until ``silence(0)``)."""
        self.faults.silence(seconds, self.clock.monotonic_ns())

    def _check_disconnect(self) -> bool:
        """Apply a requested ``disconnect`` fault: stop both threads and close the link."""
        if self.faults.disconnect_requested.is_set():
            self._running.clear()
            self._close_link()
            return True
        return False

    # ------------------------------------------------------------------ the stream thread
    def _stream(self) -> None:
        clock = self.clock
        while self._running.is_set():
            if not self._is_streaming():
                self._wake.wait(_POLL_S)
                self._wake.clear()
                continue
            period_ns = int(1e9 / self._stream_rate_hz())
            real_s_per_ns = 1e-9 / (real_time_factor(clock) or 1.0)  # mock-clock ns -> real seconds
            next_ns = clock.monotonic_ns()
            while self._running.is_set() and self._is_streaming():
                now = clock.monotonic_ns()
                if now < next_ns:
                    clock.sleep(min((next_ns - now) * 1e-9, _POLL_S))
                    continue
                if now - next_ns > _MAX_LAG_S * 1e9:  # stalled for long (machine overloaded): do not burst
                    skipped = (now - next_ns) // period_ns
                    self.late_skipped += int(skipped)
                    next_ns += skipped * period_ns
                next_ns += period_ns
                if self._check_disconnect():
                    return
                if self.faults.is_silent(now):
                    continue
                # the device's own timeline: this sample is due at next_ns - period (mock clock); when
                # this thread runs late, the sample leaves now but carries the time it was due (what a
                # timestamping interface would record for a device that keeps its rate). The two clocks are
                # read together, not `now` from the loop's top: a thread preempted in between stamped one
                # sample late, and the samples after it fell before it (false gaps in the driver's stamps)
                t_clk, wall = clock_and_wall(clock)
                self.sample_due_wall_s = wall - (t_clk - (next_ns - period_ns)) * real_s_per_ns
                w = self._send_sample()
                if w is None:
                    continue
                self.samples_sent += 1
                if self.on_sample is not None:
                    self.on_sample(clock.monotonic_ns(), w)
