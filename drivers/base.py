"""The two device interfaces: :class:`ForceTorqueSensor` and :class:`Arm`.

Modelled on python-can's ``BusABC``: one small abstract interface, many
backends behind it.  A backend implements a handful of ``_``-prefixed hooks; the
base class owns the reader thread, sequence numbers, the software bias, the
fan-out to subscribers, staleness detection and the health counters, so every
backend behaves the same.
"""
from __future__ import annotations

import abc
import collections
import logging
import threading
from dataclasses import dataclass
from typing import Callable, Generic, Iterable, Sequence, TypeVar

from .clock import Clock, MonotonicClock
from .errors import DeviceTimeout, DriverError
from .types import ArmState, DeviceInfo, SensorHealth, Vec3, Vec6, WrenchSample, WrenchStatus

__all__ = ["Subscription", "RawWrench", "ForceTorqueSensor", "Arm", "ForceModeType"]

log = logging.getLogger(__name__)
T = TypeVar("T")


class Subscription(Generic[T]):
    """A bounded FIFO of samples for one consumer.

    When full, the *oldest* sample is discarded and ``dropped`` counts it, so a
    slow consumer never blocks the driver thread.
    """

    def __init__(self, maxsize: int, on_close: Callable[["Subscription[T]"], None] | None = None) -> None:
        if maxsize <= 0:
            raise ValueError(f"subscription maxsize must be positive, got {maxsize}")
        self._q: collections.deque[T] = collections.deque()
        self._maxsize = maxsize
        self._cv = threading.Condition()
        self._on_close = on_close
        self.dropped = 0
        self.closed = False

    def put(self, item: T) -> None:
        with self._cv:
            if len(self._q) >= self._maxsize:
                self._q.popleft()
                self.dropped += 1
            self._q.append(item)
            self._cv.notify()

    def get(self, timeout: float | None = None) -> T | None:
        """Next sample, or ``None`` after ``timeout`` seconds (real time) without one."""
        with self._cv:
            if not self._q:
                self._cv.wait(timeout)
            return self._q.popleft() if self._q else None

    def drain(self) -> list[T]:
        """All queued samples, oldest first, without waiting."""
        with self._cv:
            items = list(self._q)
            self._q.clear()
            return items

    def __len__(self) -> int:
        return len(self._q)

    def close(self) -> None:
        self.closed = True
        if self._on_close is not None:
            self._on_close(self)

    def __enter__(self) -> "Subscription[T]":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True, slots=True)
class RawWrench:
    """What a backend's ``_read`` returns for one decoded device frame."""

    force_n: Vec3
    torque_nm: Vec3
    device_counter: int | None = None
    status: WrenchStatus = WrenchStatus.OK
    #: host receive time if the backend knows it better than "now" (e.g. python-can's msg.timestamp)
    host_ns: int | None = None


class _Fanout(Generic[T]):
    def __init__(self) -> None:
        self._subs: list[Subscription[T]] = []
        self._lock = threading.Lock()

    def subscribe(self, maxsize: int) -> Subscription[T]:
        sub: Subscription[T] = Subscription(maxsize, on_close=self._remove)
        with self._lock:
            self._subs = [*self._subs, sub]
        return sub

    def _remove(self, sub: Subscription[T]) -> None:
        with self._lock:
            self._subs = [s for s in self._subs if s is not sub]

    def publish(self, item: T) -> None:
        for s in self._subs:  # copy-on-write list: no lock on the hot path
            s.put(item)

    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self._subs)


class _StreamDevice(abc.ABC, Generic[T]):
    """What every device read by one background thread shares (:class:`ForceTorqueSensor` and
    :class:`drivers.camera.Camera`): the clock, the fan-out of items of type ``T``, the latest
    item, the sequence counter, the reader thread's lifecycle and the error that ended it.

    A subclass calls :meth:`_start_reader` once its device is open and :meth:`_stop_reader`
    to stop; it implements ``_close`` (release the device).
    """

    def __init__(self, clock: Clock | None) -> None:
        self.clock: Clock = clock or MonotonicClock()
        self._fan: _Fanout[T] = _Fanout()
        self._latest: T | None = None
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._cv = threading.Condition()
        self._error: BaseException | None = None

    @abc.abstractmethod
    def _close(self) -> None:
        """Stop the stream (when still possible) and release the device."""

    def _start_reader(self, target: Callable[[], None], name: str) -> None:
        """Run ``target`` on a daemon thread called ``name``; it loops while ``_running`` is set."""
        self._running.set()
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    @property
    def reader_native_id(self) -> int | None:
        """The OS thread id of the reader thread while it runs (to give it a scheduling priority), else None."""
        t = self._thread
        return t.native_id if t is not None and t.is_alive() else None

    def _stop_reader(self) -> None:
        """Stop the reader thread (waiting up to 2 s real time for it), then ``_close`` the device.

        Safe to call twice; an error while closing is logged, never raised, so it cannot
        hide the reason the device was stopped.
        """
        self._running.clear()
        t, self._thread = self._thread, None
        if t is not None:
            t.join(timeout=2.0)
        try:
            self._close()
        except Exception:
            log.exception("error while closing %s", type(self).__name__)

    @property
    def error(self) -> BaseException | None:
        """The error that ended the reader thread, if any."""
        return self._error


class ForceTorqueSensor(_StreamDevice[WrenchSample]):
    """A six-axis force-torque sensor streaming :class:`WrenchSample` s.

    Use as a context manager (``with open_ft(spec) as ft: ...``) or call
    :meth:`start` / :meth:`stop`.  A background thread reads the device; consumers
    call :meth:`latest` or take the full stream through :meth:`subscribe`.

    Backends implement ``_open``, ``_close``, ``_read`` and optionally
    ``_device_bias`` and ``_stop_stream``.
    """

    #: the device's nominal output rate (Hz), used for staleness and gap checks
    nominal_rate_hz: float = 1000.0
    #: nanoseconds per unit of ``WrenchSample.device_counter`` when that counter is the device's
    #: clock (a log can then stamp samples with device time); None for a plain counter or none
    device_counter_tick_ns: int | None = None

    def __init__(self, *, clock: Clock | None = None, stale_after_s: float = 0.020) -> None:
        super().__init__(clock)
        self.stale_after_s = stale_after_s
        self._bias: Vec6 = (0.0,) * 6  # type: ignore[assignment]
        self._stale = False
        self._stale_callbacks: list[Callable[[bool], None]] = []
        # health counters (mutated by the reader thread only)
        self._n_samples = 0
        self._n_drops = 0
        self._n_crc = 0
        self._n_framing = 0
        self._n_resyncs = 0
        self._n_stale = 0
        self._info: DeviceInfo | None = None

    # ------------------------------------------------------------------ backend hooks
    @abc.abstractmethod
    def _open(self) -> DeviceInfo:
        """Open the device, identify it, configure it and start its stream."""

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> Sequence[RawWrench]:
        """Block up to ``timeout_s`` for device data; return the frames decoded (maybe none).

        Raise :class:`~drivers.errors.ConnectionLost` when the device is gone.
        Count protocol problems with :meth:`_count`.
        """

    def _device_bias(self) -> bool:
        """Send the device's own bias/zero command; return False if it has none."""
        return False

    # ------------------------------------------------------------------ counters for backends
    def _count(self, *, drops: int = 0, crc: int = 0, framing: int = 0, resyncs: int = 0) -> None:
        self._n_drops += drops
        self._n_crc += crc
        self._n_framing += framing
        self._n_resyncs += resyncs

    # ------------------------------------------------------------------ public API
    @property
    def info(self) -> DeviceInfo:
        if self._info is None:
            raise DriverError("sensor not started: no device identity yet")
        return self._info

    def start(self) -> "ForceTorqueSensor":
        if self._thread is not None:
            return self
        # a restart after an error (reconnect) begins with a clean slate
        self._error = None
        self._stale = False
        self._info = self._open()
        self._start_reader(self._reader, f"ft-{self._info.kind}")
        return self

    def stop(self) -> None:
        self._stop_reader()

    def __enter__(self) -> "ForceTorqueSensor":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def latest(self) -> WrenchSample | None:
        """The most recent raw sample (``None`` before the first one)."""
        return self._latest

    def latest_compensated(self) -> WrenchSample | None:
        """The most recent sample with the software bias (from :meth:`tare`) removed."""
        s = self._latest
        if s is None:
            return None
        b = self._bias
        return WrenchSample(
            s.host_ns, s.seq,
            (s.force_n[0] - b[0], s.force_n[1] - b[1], s.force_n[2] - b[2]),
            (s.torque_nm[0] - b[3], s.torque_nm[1] - b[4], s.torque_nm[2] - b[5]),
            s.device_counter, s.status,
        )

    @property
    def bias(self) -> Vec6:
        """Software bias (N, Nm) subtracted by :meth:`latest_compensated`."""
        return self._bias

    def subscribe(self, maxsize: int = 10_000) -> Subscription[WrenchSample]:
        """A bounded queue receiving every sample from now on."""
        return self._fan.subscribe(maxsize)

    def wait_for_sample(self, after_seq: int = -1, timeout_s: float = 1.0) -> WrenchSample:
        """Block (real time) until a sample with ``seq > after_seq`` arrives."""
        with self._cv:
            ok = self._cv.wait_for(lambda: self._latest is not None and self._latest.seq > after_seq or self._error is not None,
                                   timeout_s)
        if self._error is not None:
            raise self._error
        if not ok or self._latest is None:
            raise DeviceTimeout(f"no force-torque sample within {timeout_s:.3f} s")
        return self._latest

    def tare(self, n_samples: int = 100, timeout_s: float = 2.0, use_device_bias: bool = True) -> Vec6:
        """Zero the sensor: the device's own bias command when it has one, then a
        software bias equal to the mean of the next ``n_samples`` samples.

        Call it at rest, out of contact. Returns the software bias (N, Nm).
        """
        if n_samples <= 0:
            raise ValueError(f"tare needs a positive number of samples, got {n_samples}")
        if use_device_bias:
            t_bias = self.clock.monotonic_ns()
            if self._device_bias():
                # let the device apply its bias before averaging what remains: skip the
                # samples already in flight (at least 2 periods and 50 ms after the command;
                # a USB-serial CAN adapter queues up to ~20 ms of frames)
                settle_ns = int(max(2.0 / self.nominal_rate_hz, 0.050) * 1e9)
                s = self.wait_for_sample(timeout_s=timeout_s)
                while s.host_ns < t_bias + settle_ns:
                    s = self.wait_for_sample(after_seq=s.seq, timeout_s=timeout_s)
        with self.subscribe(maxsize=n_samples + 16) as sub:
            acc = [0.0] * 6
            got = 0
            deadline = self.clock.monotonic_ns() + int(timeout_s * 1e9)
            while got < n_samples:
                s = sub.get(timeout=min(timeout_s, 0.1))
                if s is None:
                    if self._error is not None:
                        raise self._error
                    if self.clock.monotonic_ns() > deadline:
                        raise DeviceTimeout(f"tare: only {got} of {n_samples} samples within {timeout_s} s")
                    continue
                w = s.wrench()
                for i in range(6):
                    acc[i] += w[i]
                got += 1
        self._bias = tuple(a / n_samples for a in acc)  # type: ignore[assignment]
        return self._bias

    def age(self) -> float:
        """Seconds since the last sample was received (``inf`` before the first)."""
        s = self._latest
        if s is None:
            return float("inf")
        return (self.clock.monotonic_ns() - s.host_ns) * 1e-9

    @property
    def is_stale(self) -> bool:
        return self.age() > self.stale_after_s

    def add_stale_callback(self, cb: Callable[[bool], None]) -> None:
        """``cb(True)`` when the stream goes silent for ``stale_after_s``, ``cb(False)`` when it resumes."""
        self._stale_callbacks.append(cb)

    def health(self) -> SensorHealth:
        s = self._latest
        return SensorHealth(
            samples=self._n_samples,
            drops=self._n_drops + self._fan.dropped,
            crc_errors=self._n_crc,
            framing_errors=self._n_framing,
            resyncs=self._n_resyncs,
            stale_events=self._n_stale,
            last_host_ns=None if s is None else s.host_ns,
        )

    # ------------------------------------------------------------------ reader thread
    def _publish(self, raws: Iterable[RawWrench]) -> None:
        """Stamp, count and fan out decoded frames.

        Frames without a receive stamp of their own get host time. When one read
        returns a burst of ``k`` frames (the reader thread was late, or the link
        batches), they were produced at the device's rate, not at one instant: the
        burst is stamped back from now at the nominal period, ``now - (k-1-i)/rate``,
        never at or before the previous sample's stamp, so stamps stay strictly
        increasing and sample spacing stays meaningful for filters.
        """
        raws = list(raws)
        if not raws:
            return
        now = self.clock.monotonic_ns()
        period_ns = int(1e9 / self.nominal_rate_hz) if self.nominal_rate_hz > 0 else 0
        prev = self._latest.host_ns if self._latest is not None else None
        k = len(raws)
        for i, r in enumerate(raws):
            if r.host_ns is not None:
                t = r.host_ns
                if prev is not None and t <= prev:  # stamps stay strictly increasing
                    t = prev + 1
            else:
                t = now - (k - 1 - i) * period_ns
                if prev is not None and t <= prev:
                    t = prev + 1
            prev = t
            s = WrenchSample(t, self._seq, r.force_n, r.torque_nm, r.device_counter, r.status)
            self._seq += 1
            self._n_samples += 1
            self._latest = s
            self._fan.publish(s)
        with self._cv:
            self._cv.notify_all()

    def _set_stale(self, stale: bool, warn: bool = True) -> None:
        """Mark the stream stale (or fresh again) and run the stale callbacks; ``warn``: log the
        "no sample" warning (not when a reader error is the cause: that has its own line)."""
        if stale == self._stale:
            return
        self._stale = stale
        if stale:
            self._n_stale += 1
            if warn:
                log.warning("%s: no sample for more than %.0f ms", type(self).__name__, self.stale_after_s * 1e3)
        for cb in list(self._stale_callbacks):
            try:
                cb(stale)
            except Exception:
                log.exception("stale callback failed")

    def _reader(self) -> None:
        poll_s = min(0.005, self.stale_after_s / 2)
        try:
            while self._running.is_set():
                raws = self._read(poll_s)
                if raws:
                    self._publish(raws)
                    if self._stale:
                        self._set_stale(False)
                elif self._latest is not None and self.age() > self.stale_after_s:
                    self._set_stale(True)
        except BaseException as e:  # surfaced through .error, wait_for_sample and tare
            # the error first (the monitor reads .error before staleness, so it names the cause), then
            # the stale flag and its callbacks, then the log line, which can take long on a loaded host
            self._error = e
            self._set_stale(True, warn=False)
            with self._cv:
                self._cv.notify_all()
            log.error("%s reader stopped: %s", type(self).__name__, e)


class ForceModeType:
    """UR force-mode ``type`` argument (URScript manual, ``force_mode``)."""

    #: force frame transformed so its y axis points along the TCP speed
    POINT = 1
    #: force frame not transformed: the task frame as given (the usual choice)
    FRAME = 2
    #: the task frame's x axis is projected onto the plane orthogonal to the TCP speed
    MOTION = 3


class Arm(abc.ABC):
    """A robot arm with a TCP, position and force control (UR semantics).

    Poses are ``(x, y, z, rx, ry, rz)`` in the base frame (m, rad); speeds m/s,
    accelerations m/s^2. All motion methods raise
    :class:`~drivers.errors.ProtectiveStop` if the arm's safety system has
    stopped it, and :class:`~drivers.errors.ConnectionLost` if the controller is
    gone. Implementations must make :meth:`stop` safe to call at any time,
    from any state, including after an error.
    """

    clock: Clock

    # ------------------------------------------------------------------ lifecycle
    @abc.abstractmethod
    def connect(self) -> DeviceInfo:
        """Connect, identify the arm and check it can be commanded."""

    @abc.abstractmethod
    def close(self) -> None:
        """Leave force mode, stop motion and disconnect (safe to call twice)."""

    def __enter__(self) -> "Arm":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    @abc.abstractmethod
    def info(self) -> DeviceInfo: ...

    # ------------------------------------------------------------------ state
    @abc.abstractmethod
    def state(self) -> ArmState:
        """The most recent state sample."""

    @abc.abstractmethod
    def subscribe(self, maxsize: int = 10_000) -> Subscription[ArmState]:
        """A bounded queue of every state sample from now on."""

    @abc.abstractmethod
    def check_ready(self) -> None:
        """Raise :class:`ArmNotReady` / :class:`ProtectiveStop` unless motion can be commanded."""

    # ------------------------------------------------------------------ motion
    @abc.abstractmethod
    def move_linear(self, pose: Vec6, speed_m_s: float, accel_m_s2: float, asynchronous: bool = False) -> None:
        """Linear move of the TCP to ``pose`` (UR ``moveL``)."""

    @abc.abstractmethod
    def speed_linear(self, twist: Vec6, accel_m_s2: float, duration_s: float = 0.0) -> None:
        """Constant TCP velocity ``twist`` (m/s, rad/s) (UR ``speedL``)."""

    @abc.abstractmethod
    def stop_linear(self, decel_m_s2: float = 2.0) -> None:
        """Decelerate the TCP to rest (UR ``stopL``)."""

    @abc.abstractmethod
    def move_until_contact(self, twist: Vec6, direction: Vec6 | None = None, accel_m_s2: float = 0.5) -> bool:
        """Move at ``twist`` until the arm detects contact (UR ``moveUntilContact``)."""

    @abc.abstractmethod
    def force_mode(self, task_frame: Vec6, selection: Sequence[int], wrench: Vec6,
                   limits: Vec6, mode: int = ForceModeType.FRAME) -> None:
        """Enter/update force mode (UR ``force_mode``): compliant axes (``selection`` = 1)
        track ``wrench`` (N, Nm, in ``task_frame``); ``limits`` are the max speed (m/s,
        rad/s) on compliant axes and the allowed deviation on the others."""

    @abc.abstractmethod
    def force_mode_stop(self) -> None:
        """Leave force mode (UR ``end_force_mode``)."""

    @abc.abstractmethod
    def zero_ft_sensor(self) -> None:
        """Zero the arm's built-in F/T sensor (UR ``zero_ftsensor``)."""

    @abc.abstractmethod
    def set_payload(self, mass_kg: float, cog_m: Vec3 | None = None) -> None:
        """Declare the tool payload (UR ``set_payload``)."""

    @abc.abstractmethod
    def is_steady(self) -> bool:
        """True when the arm is at rest."""

    @abc.abstractmethod
    def async_progress(self) -> int:
        """Progress of the running asynchronous move: < 0 when none is running."""

    def stop(self) -> None:
        """Emergency-safe stop: leave force mode, then stop motion. Never raises."""
        for step in (self.force_mode_stop, self.stop_linear):
            try:
                step()
            except Exception:
                log.exception("arm stop: %s failed", step.__name__)

    @property
    def in_force_mode(self) -> bool:
        """Whether this driver believes force mode is active."""
        return False

    def heartbeat(self) -> None:
        """Called by the controlling loop every period while it watches a motion. Backends with a
        controller-side watchdog (the UR's RTDE watchdog) stop feeding it when the heartbeats stop,
        so a hung or dead client stops the arm. Default: nothing."""
