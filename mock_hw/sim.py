"""In-process simulated arm and F/T sensor on a :class:`~mock_hw.clock.SimClock`.

For fast, exactly reproducible tests of the probe: no threads, no sockets. The
clock's ticks step the :class:`~mock_hw.world.ContactWorld`, then the sensor
publishes a sample and the arm a state sample (at their own rates), so a
routine that only ever waits with ``clock.sleep`` sees the world evolve exactly
as it would in real time, just faster. (The end-to-end path through ur_rtde and
the wire-level mocks is tested elsewhere.)

Use :func:`sim_rig` to get a wired-up ``(clock, world, arm, ft)``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from drivers.base import Arm, ForceModeType, ForceTorqueSensor, RawWrench, Subscription, _Fanout
from drivers.errors import ArmNotReady, ConnectionLost, DeviceTimeout, DriverError, ProtectiveStop
from drivers.types import ArmState, DeviceInfo, RobotMode, SafetyMode, Vec3, Vec6, WrenchSample, WrenchStatus

from .clock import SimClock
from .world import ContactWorld, WorldConfig

__all__ = ["SimForceTorqueSensor", "SimArm", "SimRig", "sim_rig"]

log = logging.getLogger(__name__)


class _Schedule:
    """A fixed rate on simulated time: :meth:`due` is true once per period (ns of the clock).

    A tick that comes late (the clock stepped over several periods) counts once: the
    schedule skips the periods it missed, as a device that publishes its latest value would.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(round(1e9 / rate_hz))
        self.next_ns: int | None = None

    def start(self, now_ns: int) -> None:
        """The first period ends one period after ``now_ns``."""
        self.next_ns = now_ns + self.period_ns

    def due(self, t_ns: int) -> bool:
        """Whether a period ended at or before ``t_ns`` since the last call that returned True."""
        if self.next_ns is None or t_ns < self.next_ns:
            return False
        while self.next_ns <= t_ns:
            self.next_ns += self.period_ns
        return True


class SimForceTorqueSensor(ForceTorqueSensor):
    """A force-torque sensor fed by ``source()`` (6 values, sensor frame) on every
    ``1 / rate_hz`` of simulated time.

    No reader thread: samples are published from the clock's tick callback, so
    everything is deterministic. Fault injection: :meth:`silence` (the stream stops,
    staleness then fires as on hardware), :meth:`resume`, :meth:`disconnect` (the
    stream ends with :class:`ConnectionLost`). Channels beyond ``range_n`` /
    ``range_nm`` are clipped and flagged ``SATURATED``.
    """

    def __init__(self, source: Callable[[], Sequence[float]], clock: SimClock, *, rate_hz: float = 1000.0,
                 kind: str = "sim-ft", range_n: float = 200.0, range_nm: float = 10.0,
                 stale_after_s: float = 0.020) -> None:
        super().__init__(clock=clock, stale_after_s=stale_after_s)
        if rate_hz <= 0:
            raise ValueError(f"sensor rate must be positive, got {rate_hz} Hz")
        self._source = source
        self._sim_clock = clock
        self.nominal_rate_hz = float(rate_hz)
        self._schedule = _Schedule(rate_hz)
        self._kind = kind
        self._range = np.array([range_n] * 3 + [range_nm] * 3)
        self._silent = False
        self._started = False

    # -- backend hooks (the tick callback does the work; no reader thread)
    def _open(self) -> DeviceInfo:
        return DeviceInfo(kind=self._kind, model="simulated", address=f"sim:{self._kind}")

    def _close(self) -> None:
        self._sim_clock.remove_tick(self._on_tick)

    def _read(self, timeout_s: float) -> Sequence[RawWrench]:
        return []

    def start(self) -> "SimForceTorqueSensor":
        if self._started:
            return self
        self._info = self._open()
        self._started = True
        self._running.set()
        self._schedule.start(self._sim_clock.monotonic_ns())
        self._sim_clock.add_tick(self._on_tick)
        return self

    def stop(self) -> None:
        self._running.clear()
        if self._started:
            self._started = False
            self._close()

    # -- fault injection
    def silence(self) -> None:
        """Stop publishing (a sensor that goes quiet)."""
        self._silent = True

    def resume(self) -> None:
        self._silent = False

    def disconnect(self) -> None:
        """End the stream with ConnectionLost (as a pulled cable would)."""
        self._error = ConnectionLost(f"{self._kind}: simulated disconnect")
        self._silent = True
        self._set_stale(True)

    # -- the tick callback
    def _on_tick(self, t_ns: int) -> None:
        if not self._schedule.due(t_ns):
            return
        if self._silent:
            if self._latest is not None and self.age() > self.stale_after_s:
                self._set_stale(True)
            return
        w = np.asarray(self._source(), dtype=float)
        status = WrenchStatus.OK
        over = np.abs(w) >= self._range
        if over.any():
            status = WrenchStatus.SATURATED
            for i in np.flatnonzero(over):
                status |= WrenchStatus(1 << int(i))
            w = np.clip(w, -self._range, self._range)
        v = w.tolist()
        self._publish([RawWrench((v[0], v[1], v[2]), (v[3], v[4], v[5]),
                                 device_counter=self._seq, status=status, host_ns=t_ns)])
        if self._stale:
            self._set_stale(False)

    # -- blocking helpers re-done on simulated time
    def wait_for_sample(self, after_seq: int = -1, timeout_s: float = 1.0) -> WrenchSample:
        deadline = self._sim_clock.monotonic_ns() + int(timeout_s * 1e9)
        while True:
            if self._error is not None:
                raise self._error
            s = self._latest
            if s is not None and s.seq > after_seq:
                return s
            if self._sim_clock.monotonic_ns() >= deadline:
                raise DeviceTimeout(f"no force-torque sample within {timeout_s:.3f} s")
            self._sim_clock.advance_ticks(1)

    def tare(self, n_samples: int = 100, timeout_s: float = 2.0, use_device_bias: bool = True) -> Vec6:
        if n_samples <= 0:
            raise ValueError(f"tare needs a positive number of samples, got {n_samples}")
        with self.subscribe(maxsize=n_samples + 16) as sub:
            got: list[WrenchSample] = []
            deadline = self._sim_clock.monotonic_ns() + int(timeout_s * 1e9)
            while len(got) < n_samples:
                if self._error is not None:
                    raise self._error
                if self._sim_clock.monotonic_ns() > deadline:
                    raise DeviceTimeout(f"tare: only {len(got)} of {n_samples} samples within {timeout_s} s")
                self._sim_clock.advance_ticks(1)
                got.extend(sub.drain())
        arr = np.array([s.wrench() for s in got[:n_samples]])
        self._bias = tuple(float(v) for v in arr.mean(axis=0))  # type: ignore[assignment]
        return self._bias


class SimArm(Arm):
    """The :class:`Arm` interface on a :class:`ContactWorld` and a :class:`SimClock`.

    Synchronous moves advance the clock until the world reports the motion done.
    State samples are published every ``1 / rate_hz``. Every command is recorded
    in :attr:`commands` as ``(t_ns, name)`` for tests.
    """

    def __init__(self, world: ContactWorld, clock: SimClock, *, rate_hz: float = 500.0,
                 move_timeout_s: float = 120.0) -> None:
        self.world = world
        self.clock = clock
        self._sim_clock = clock
        self._schedule = _Schedule(rate_hz)
        self._fan: _Fanout[ArmState] = _Fanout()
        self._seq = 0
        self._latest: ArmState | None = None
        self._info: DeviceInfo | None = None
        self._async = False
        self._async_start = 0.0
        self.move_timeout_s = move_timeout_s
        self.commands: list[tuple[int, str]] = []
        self._silent = False
        #: the controller-side force guard (drivers.ur_guard) as the mock controller runs it: when the
        #: magnitude of the arm's TCP force exceeds this (N), the program halts (None: no guard)
        self.controller_force_ceiling_n: float | None = None
        self.guard_tripped = False

    def silence(self) -> None:
        """Fault injection: stop publishing state samples (a stalled RTDE stream)."""
        self._silent = True

    def resume(self) -> None:
        self._silent = False

    # -- lifecycle
    def connect(self) -> DeviceInfo:
        if self._info is None:
            self._info = DeviceInfo(kind="sim-arm", model="simulated UR", address="sim:arm")
            self._schedule.start(self._sim_clock.monotonic_ns())
            self._sim_clock.add_tick(self._on_tick)
            self._latest = self._make_state(self._sim_clock.monotonic_ns())
        return self._info

    def close(self) -> None:
        if self._info is not None:
            self.stop()
            self._sim_clock.remove_tick(self._on_tick)
            self._info = None

    @property
    def info(self) -> DeviceInfo:
        if self._info is None:
            raise DriverError("arm not connected")
        return self._info

    # -- state
    def _make_state(self, t_ns: int) -> ArmState:
        w = self.world
        s = ArmState(
            host_ns=t_ns, seq=self._seq,
            tcp_pose=tuple(w.tcp_pose().tolist()),  # type: ignore[arg-type]
            tcp_speed=tuple(w.tcp_speed().tolist()),  # type: ignore[arg-type]
            joint_positions_rad=tuple(w.joint_positions().tolist()),  # type: ignore[arg-type]
            robot_mode=RobotMode(w.robot_mode()), safety_mode=SafetyMode(w.safety_mode()),
            tcp_wrench=tuple(w.ur_tcp_wrench().tolist()),  # type: ignore[arg-type]
            device_time_s=t_ns * 1e-9, program_running=not self.guard_tripped,
            guard_state=None if self.controller_force_ceiling_n is None else (2 if self.guard_tripped else 1),
        )
        self._seq += 1
        return s

    def _on_tick(self, t_ns: int) -> None:
        ceiling = self.controller_force_ceiling_n
        if ceiling is not None and not self.guard_tripped:
            f = self.world.ur_tcp_wrench()
            if float(np.linalg.norm(f[:3])) > ceiling:  # the guard thread's check, every control cycle
                self.guard_tripped = True
                self.world.force_mode_stop()  # halt: the program's end stops the arm and force mode
                self.world.stop_linear(10.0)
        if not self._schedule.due(t_ns):
            return
        if self._silent:
            return
        s = self._make_state(t_ns)
        self._latest = s
        self._fan.publish(s)

    def state(self) -> ArmState:
        if self._latest is None:
            raise DriverError("arm not connected")
        return self._latest

    def subscribe(self, maxsize: int = 10_000) -> Subscription[ArmState]:
        return self._fan.subscribe(maxsize)

    def check_ready(self) -> None:
        if self._info is None:
            raise ArmNotReady("arm not connected")
        sm = SafetyMode(self.world.safety_mode())
        if not sm.allows_motion:
            raise ProtectiveStop(f"arm in {sm.name}: {self.world.protective_stop_reason}", int(sm))
        if self.guard_tripped:
            raise ArmNotReady("the control script is not running (halted by the controller-side force guard)")

    # -- motion
    def _cmd(self, name: str) -> None:
        self.commands.append((self._sim_clock.monotonic_ns(), name))

    def move_linear(self, pose: Vec6, speed_m_s: float, accel_m_s2: float, asynchronous: bool = False) -> None:
        self._cmd("move_linear")
        self.check_ready()
        if not speed_m_s > 0 or not accel_m_s2 > 0:
            raise ValueError(f"moveL needs positive speed and acceleration, got {speed_m_s}, {accel_m_s2}")
        self.world.move_linear(pose, speed_m_s, accel_m_s2)
        self._async = asynchronous
        self._async_start = float(np.linalg.norm(np.asarray(pose[:3]) - self.world.tcp_pose()[:3]))
        if asynchronous:
            return
        deadline = self._sim_clock.monotonic_ns() + int(self.move_timeout_s * 1e9)
        while not self.world.motion_done():
            self.check_ready()
            if self._sim_clock.monotonic_ns() > deadline:
                raise DeviceTimeout(f"moveL did not finish within {self.move_timeout_s} s")
            self._sim_clock.advance_ticks(1)
        self.check_ready()

    def speed_linear(self, twist: Vec6, accel_m_s2: float, duration_s: float = 0.0) -> None:
        self._cmd("speed_linear")
        self.check_ready()
        self.world.speed_linear(twist, accel_m_s2, duration_s)
        self._async = False

    def stop_linear(self, decel_m_s2: float = 2.0) -> None:
        self._cmd("stop_linear")
        self.world.stop_linear(decel_m_s2)  # ignored by the world during a protective stop (already stopped)
        self._async = False

    def move_until_contact(self, twist: Vec6, direction: Vec6 | None = None, accel_m_s2: float = 0.5) -> bool:
        self._cmd("move_until_contact")
        self.check_ready()
        self.world.move_until_contact(twist, accel_m_s2)
        deadline = self._sim_clock.monotonic_ns() + int(self.move_timeout_s * 1e9)
        while not self.world.contact_detected:
            self.check_ready()
            if self._sim_clock.monotonic_ns() > deadline:
                self.world.stop_linear(2.0)
                return False
            self._sim_clock.advance_ticks(1)
        while not self.world.motion_done():
            self._sim_clock.advance_ticks(1)
        return True

    def force_mode(self, task_frame: Vec6, selection: Sequence[int], wrench: Vec6, limits: Vec6,
                   mode: int = ForceModeType.FRAME) -> None:
        self._cmd("force_mode")
        self.check_ready()
        self.world.force_mode(task_frame, selection, wrench, limits, mode)

    def force_mode_stop(self) -> None:
        self._cmd("force_mode_stop")
        self.world.force_mode_stop()

    def zero_ft_sensor(self) -> None:
        self._cmd("zero_ft_sensor")
        self.world.zero_ft()

    def set_payload(self, mass_kg: float, cog_m: Vec3 | None = None) -> None:
        self._cmd("set_payload")
        self.world.set_payload(mass_kg, cog_m)

    def is_steady(self) -> bool:
        return self.world.is_steady()

    def async_progress(self) -> int:
        if not self._async or self.world.motion_done():
            return -1
        return 0

    @property
    def in_force_mode(self) -> bool:
        return self.world.in_force_mode

    @property
    def motion_commands(self) -> list[str]:
        """Names of the commands that could move the arm, in order."""
        moving = {"move_linear", "speed_linear", "move_until_contact", "force_mode"}
        return [n for _, n in self.commands if n in moving]


@dataclass
class SimRig:
    """A simulated cell: the clock drives the world, then the sensor and the arm."""

    clock: SimClock
    world: ContactWorld
    arm: SimArm
    ft: SimForceTorqueSensor

    def __enter__(self) -> "SimRig":
        self.arm.connect()
        self.ft.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.ft.stop()
        self.arm.close()


def sim_rig(config: WorldConfig | None = None, *, seed: int = 0, ft_rate_hz: float = 1000.0,
            arm_rate_hz: float = 500.0, ft_source: str = "ft", tick_s: float = 0.001,
            start_ns: int = 0, ft_range_n: float = 200.0) -> SimRig:
    """Build a :class:`SimRig`: ``ft_source`` is ``"ft"`` (the external sensor) or
    ``"ur"`` (the arm's built-in sensor, base frame); ``ft_range_n``: the sensor's force range
    (beyond it samples are clipped and flagged overloaded). Start it with ``with rig:``."""
    clock = SimClock(start_ns=start_ns, tick_s=tick_s)
    world = ContactWorld(config, seed=seed, start_ns=start_ns)
    clock.add_tick(world.advance_to)
    arm = SimArm(world, clock, rate_hz=arm_rate_hz)
    if ft_source == "ft":
        src: Callable[[], Sequence[float]] = world.ft_wrench
    elif ft_source == "ur":
        src = world.ur_tcp_wrench
    else:
        raise ValueError(f"ft_source must be 'ft' or 'ur', got {ft_source!r}")
    ft = SimForceTorqueSensor(src, clock, rate_hz=ft_rate_hz, kind=f"sim-{ft_source}", range_n=ft_range_n)
    return SimRig(clock, world, arm, ft)
