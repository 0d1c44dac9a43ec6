"""The probing routine: a safe, force-controlled drag that turns Ft/Fn into friction.

:func:`run_probe` is a state machine over the :class:`~drivers.base.Arm` and
:class:`~drivers.base.ForceTorqueSensor` interfaces and a :class:`~drivers.clock.Clock`:

``approach`` (rise, cross over and descend onto the stand-off pose above the target) -> ``tare`` (at rest,
out of contact: the tare window) -> ``contact`` (fast descent to the search start,
then speedL along -normal until the compensated normal force crosses the
threshold, or fail "no contact within N mm") -> ``preload`` (force mode along the
normal until the force has settled at the target) -> ``slide`` (speedL along the
drag direction while force mode holds the normal force) -> ``unload`` (ramp the
force target down, leave force mode) -> ``retract`` (moveL along the normal to the
stand-off height, then to the approach pose) -> ``tare`` again (drift).
Every phase entry/exit is a ``ProbeEvent`` in the session log.

Safety monitor, every ``safety.control_period_s`` (all motions are commanded
asynchronously so the monitor never waits on the arm): normal force above
``max_normal_force_n`` or tangential above ``max_tangential_force_n`` (every
new sample is checked, not only the last), no F/T sample for ``ft_stale_s`` or
a sensor error, no arm state for ``arm_stale_s``, the monitor
itself not running for longer than ``overrun_s`` (a stalled loop is as
blind as a silent stream: abort ``overrun``), the arm's own TCP force exceeding the
sensor's by more than ``max_force_mismatch_n`` (a sensor that streams but does not see
the contact: abort ``sensor_mismatch``), the arm's safety mode (protective stop,
e-stop ...), the TCP leaving the workspace box, the probe's time limit, a stop signal
(Ctrl-C, SIGTERM, SIGHUP: :mod:`probe.signals`) and any exception. Any of them: leave
force mode and stop at once (``stopL`` with ``stop_decel_mm_s2``), log the abort with its
reason, then retract ``abort_retract_mm`` along the normal when that is safe (the arm is
not in a protective stop and still connected); the arm is never left in force mode. A
second stop signal while stopping is held until the abort is recorded and skips the
back-off. A stop signal re-raises as :class:`ProbeInterrupted` (a ``KeyboardInterrupt``)
after the cleanup, carrying the result and the signal. The garbage collector is paused for
the probe (:mod:`probe.realtime`).

The samples the routine receives are logged (``log_streams=True``) and the very
same arrays are handed to :func:`probe.friction.extract_friction`, so replaying
the log reproduces the result bit for bit.
"""
from __future__ import annotations

import bisect
import contextlib
import dataclasses
import logging
import math
import signal
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.base import Arm, ForceModeType, ForceTorqueSensor
from drivers.clock import Clock, real_time_factor
from drivers.errors import ConnectionLost, DriverError, ProtectiveStop, UnsupportedCommand
from drivers.types import ArmState, GuardState, SafetyMode, WrenchSample, WrenchStatus
from logs.messages import ProbeEvent, rotvec_to_quat

from .config import ProbeConfig, Target
from . import realtime, signals
from .friction import FrictionResult, ProbeData, extract_friction
from .record import EVENTS_TOPIC, METADATA_PREFIX, RESULT_TOPIC, probe_metadata, result_message, write_friction_samples

__all__ = [
    "run_probe", "ProbeResult", "ProbeStatus", "EventRecord", "AbortReason", "ProbeInterrupted", "ProbeLog",
    "LoopStats", "RunOptions", "MovesResult", "run_moves", "MOVES_EVENT_ID",
]

_logger = logging.getLogger(__name__)

_MM = 1e-3


class ProbeLog(Protocol):
    """The part of :class:`logs.SessionLog` the routine uses."""

    def log_wrench(self, sample: WrenchSample, topic: str = ..., frame_id: str = ..., *,
                   device_tick_ns: int | None = ...) -> Any: ...

    def log_arm_state(self, state: ArmState) -> Any: ...

    def write(self, topic: str, msg: Any, log_time_ns: int) -> Any: ...

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None: ...


@dataclass(frozen=True)
class EventRecord:
    stamp_ns: int
    phase: str
    event: str  #: enter, exit, abort, info
    detail: str = ""


@dataclass(frozen=True)
class AbortReason:
    #: over_force, stale_ft, stale_arm, overrun, sensor_error, protective_stop, controller_guard, timeout, interrupted,
    #: no_contact, load_failed, workspace, early_contact, over_travel, sensor_sign, error
    kind: str
    detail: str
    phase: str
    stamp_ns: int
    retracted: bool = False


@dataclass(frozen=True)
class ProbeStatus:
    """Live status handed to ``status_cb`` every control period."""

    phase: str
    t_ns: int
    normal_force_n: float  #: compensated, along the normal, low-passed (20 ms); NaN before the tare
    tangential_force_n: float  #: compensated tangential magnitude, low-passed (20 ms)
    travel_mm: float  #: drag travel so far (0 outside the slide)
    tcp_pose: tuple[float, ...]

    @property
    def mu(self) -> float:
        """Live Ft/Fn (NaN while the normal force is below 1 N)."""
        return self.tangential_force_n / self.normal_force_n if self.normal_force_n >= 1.0 else math.nan


@dataclass(frozen=True, eq=False)
class ProbeResult:
    """Outcome of one probe: the friction result (None if aborted before the end), events, abort reason."""

    probe_id: int
    target: Target
    config: ProbeConfig
    friction: FrictionResult | None
    events: tuple[EventRecord, ...]
    abort: AbortReason | None
    data: ProbeData | None = field(default=None, repr=False)
    #: control-loop timing: the longest time between two monitor ticks, and how many ticks came
    #: more than two control periods after the one before (missed deadlines)
    loop: LoopStats | None = None

    @property
    def ok(self) -> bool:
        return self.abort is None and self.friction is not None and self.friction.ok

    @property
    def measurement(self) -> float | None:
        """The value for the estimator (None if aborted or withheld by a quality flag)."""
        return None if self.abort is not None or self.friction is None else self.friction.measurement


@dataclass(frozen=True)
class LoopStats:
    """How well the monitor kept its period (``safety.control_period_s``) during one probe."""

    ticks: int
    late_ticks: int  #: ticks more than two periods after the previous one
    max_gap_ms: float  #: longest time between two consecutive ticks
    p50_gap_ms: float = math.nan  #: median time between two ticks (0.1 ms resolution)
    p99_gap_ms: float = math.nan  #: 99th percentile (0.1 ms resolution)
    #: each thread's share of one core (%) over the probe (``probe.realtime.cpu_share``), largest first
    thread_cpu_pct: dict[str, float] = field(default_factory=dict)
    #: where the gaps' time went, ms (``probe.realtime.GapCauses.summary_ms``; empty on a simulated
    #: clock or where the OS has no per-thread scheduler accounting)
    gap_causes_ms: dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        return (f"{self.ticks} ticks, {self.late_ticks} late (> 2 periods), gap p50 {self.p50_gap_ms:.1f} ms, "
                f"p99 {self.p99_gap_ms:.1f} ms, longest {self.max_gap_ms:.1f} ms")


#: tick-gap histogram: 0.1 ms bins up to 100 ms (longer gaps go in the last bin; the max is kept exactly)
_GAP_BIN_NS = 100_000
_GAP_BINS = 1000


def _gap_quantile(hist: list[int], q: float) -> float:
    total = sum(hist)
    if not total:
        return math.nan
    want, acc = q * total, 0
    for i, c in enumerate(hist):
        acc += c
        if acc >= want:
            return (i + 0.5) * _GAP_BIN_NS * 1e-6
    return _GAP_BINS * _GAP_BIN_NS * 1e-6


class ProbeInterrupted(KeyboardInterrupt):
    """A stop signal (Ctrl-C, SIGTERM, SIGHUP) during a probe, raised after the arm was stopped and
    the probe recorded; ``.result`` holds what was recorded, ``.signum`` the signal."""

    def __init__(self, result: ProbeResult, signum: int = 2) -> None:
        super().__init__("probe interrupted")
        self.result = result
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


#: aborts after which the F/T sensor is not trusted for the back-off
_SENSOR_ABORTS = frozenset({"sensor_error", "stale_ft", "sensor_mismatch", "sensor_sign"})
#: back-off speed along the normal when only the arm's own force is watched (mm/s)
BLIND_RETRACT_SPEED_MM_S = 10.0


class _Abort(Exception):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


def _at_rest(st: ArmState) -> bool:
    v = st.tcp_speed
    return max(abs(v[0]), abs(v[1]), abs(v[2])) < 1e-4 and max(abs(v[3]), abs(v[4]), abs(v[5])) < 1e-3


def _task_frame(point: np.ndarray, n: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> tuple[float, ...]:
    rv = Rotation.from_matrix(np.column_stack([t1, t2, n])).as_rotvec()
    return (*map(float, point), *map(float, rv))


@dataclass(frozen=True)
class RunOptions:
    """How one probe is run besides its config and target: its log, its id, the live status callback.

    ``log``: where events, the result and the probe record go (and the streams when
    ``log_streams``); ``status_cb``: called every control period with a :class:`ProbeStatus`;
    ``force``: hand out the measurement despite quality flags; ``wrench_topic``/``frame_id``:
    where and in which frame the raw wrench is logged.
    """

    log: ProbeLog | None = None
    status_cb: Callable[[ProbeStatus], None] | None = None
    probe_id: int = 0
    force: bool = False
    log_streams: bool = True
    wrench_topic: str = "/ft/wrench"
    frame_id: str = "ft_sensor"


class _Runner:
    def __init__(self, arm: Arm, ft: ForceTorqueSensor, cfg: ProbeConfig, target: Target, clock: Clock,
                 opts: RunOptions) -> None:
        self.arm, self.ft, self.cfg, self.target, self.clock = arm, ft, cfg, target, clock
        self.slog, self.status_cb, self.probe_id = opts.log, opts.status_cb, opts.probe_id
        self.log_streams, self.wrench_topic, self.frame_id = opts.log_streams, opts.wrench_topic, opts.frame_id
        #: the sensor's device counter is a clock (ns per count): the log stamps samples with it
        self.ft_tick_ns: int | None = getattr(ft, "device_counter_tick_ns", None)
        self.n, self.t1, self.t2 = cfg.frame(target)
        self.p_target = np.array(target.point_m)
        self.rot = tuple(cfg.target.tool_rotvec_rad)
        self.R_sensor_tcp = Rotation.from_rotvec(cfg.tool.sensor_rotvec_rad).as_matrix()
        self.events: list[EventRecord] = []
        self.phase = "idle"
        # buffers (exactly what is logged)
        self.w_ns: list[int] = []
        self.w_seq: list[int] = []
        self.w_val: list[tuple[float, ...]] = []
        self.w_st: list[int] = []
        self.a_ns: list[int] = []
        self.a_seq: list[int] = []
        self.a_pos: list[tuple[float, ...]] = []
        self.a_quat: list[tuple[float, float, float, float]] = []
        self.last_state: ArmState | None = None
        self.bias: np.ndarray | None = None
        self.pre_bias_ref: np.ndarray | None = None
        self.monitor_forces = True
        self.monitor_stale = True
        #: during the fast descent: any contact (Fn >= threshold) is unexpected and aborts
        self.guard_contact = False
        #: in force mode: the TCP must not go deeper than max_travel_mm below the expected surface
        self.guard_depth = False
        self.fn = math.nan
        self.ft_mag = math.nan
        self.travel = 0.0
        self.slide_start: np.ndarray | None = None
        s = cfg.safety
        self.lo, self.hi = np.array(s.workspace_min_m) - 0.005, np.array(s.workspace_max_m) + 0.005
        self.period = s.control_period_s
        self.t_start = 0
        self.deadline = 0
        self.last_ft_ns: int | None = None
        self.aborting = False
        #: a stop signal that cut the abort back-off short (the session must end too)
        self.stop_during_retract: signals.StopSignal | None = None
        #: the F/T sensor failed or is not trusted: the abort back-off watches the arm's own force only
        self.sensor_blind = False
        #: the arm's actual_TCP_force (N, base) at the tare; None: the arm reports none
        self.arm_force_ref: tuple[float, ...] | None = None
        #: each limit is its own config value: raising one never raises another
        self.arm_stale_s = s.arm_stale_s
        self.overrun_s = s.overrun_s
        self._R_key: tuple[float, ...] | None = None
        self._R = np.eye(3)
        # loop timing: wake-up of the previous tick, counts, the longest gap
        self.prev_tick_ns: int | None = None
        self.ticks = 0
        self.late_ticks = 0
        self.max_gap_ns = 0
        #: preallocated, so a tick allocates nothing that lives on
        self.gap_hist = [0] * _GAP_BINS
        #: where the gaps' time went (real clocks on Linux only; see probe.realtime.GapCauses)
        self.sched: realtime.ThreadSchedStat | None = None
        self.causes: realtime.GapCauses | None = None

    # ------------------------------------------------------------------ logging
    def event(self, phase: str, event: str, detail: str = "", stamp_ns: int | None = None) -> int:
        t = self.clock.monotonic_ns() if stamp_ns is None else stamp_ns
        self.events.append(EventRecord(t, phase, event, detail))
        (_logger.warning if event == "abort" else _logger.info)("probe %d %s %s %s", self.probe_id, phase, event, detail)
        if self.slog is not None:
            self.slog.write(EVENTS_TOPIC, ProbeEvent(t, self.probe_id, phase, event, detail), t)
        return t

    def enter(self, phase: str, detail: str = "") -> int:
        self.phase = phase
        return self.event(phase, "enter", detail)

    # ------------------------------------------------------------------ the control period
    def drain(self) -> tuple[list[WrenchSample], list[ArmState]]:
        ws = self.ft_sub.drain()
        states = self.arm_sub.drain()
        slog = self.slog if self.log_streams else None
        for s in ws:
            self.w_ns.append(s.host_ns)
            self.w_seq.append(s.seq)
            self.w_val.append(s.wrench())
            self.w_st.append(int(s.status))
            if slog is not None:
                slog.log_wrench(s, topic=self.wrench_topic, frame_id=self.frame_id, device_tick_ns=self.ft_tick_ns)
        for st in states:
            self.a_ns.append(st.host_ns)
            self.a_seq.append(st.seq)
            self.a_pos.append(tuple(st.tcp_pose[:3]))
            self.a_quat.append(rotvec_to_quat(st.tcp_pose[3:]))
            if slog is not None:
                slog.log_arm_state(st)
        if ws:
            self.last_ft_ns = ws[-1].host_ns
        if states:
            self.last_state = states[-1]
        return ws, states

    def tick(self, sleep: bool = True) -> None:
        """Sleep one control period, take in every new sample, check every limit.

        ``sleep=False``: the same round of checks at once, between two commands that each wait for
        the controller (ur_rtde waits for the control script to take a command: 1-7 ms each on the
        mock, measured), so that a phase change never leaves the limits unchecked for the sum of
        its commands."""
        causes = self.causes
        if sleep:
            if causes is not None:
                causes.before_sleep(time.monotonic_ns(), self.sched.read())  # type: ignore[union-attr]
            self.clock.sleep(self.period)
            if causes is not None:
                causes.after_wake(time.monotonic_ns(), self.sched.read())  # type: ignore[union-attr]
        elif causes is not None:  # a sleep of no length: the gap since the last wake-up is all work
            t, sc = time.monotonic_ns(), self.sched.read()  # type: ignore[union-attr]
            causes.before_sleep(t, sc)
            causes.after_wake(t, sc, slept_flag=False)
        self.arm.heartbeat()  # a hung loop stops feeding the arm's watchdog (UR: the controller stops)
        woke = self.clock.monotonic_ns()
        gap = 0 if self.prev_tick_ns is None else woke - self.prev_tick_ns
        self.prev_tick_ns = woke
        self.ticks += 1
        self.max_gap_ns = max(self.max_gap_ns, gap)
        if self.ticks > 1:
            self.gap_hist[min(gap // _GAP_BIN_NS, _GAP_BINS - 1)] += 1
        if gap > 2 * self.period * 1e9:
            self.late_ticks += 1
        ws, _ = self.drain()
        now = self.clock.monotonic_ns()
        if self.monitor_stale and gap * 1e-9 > self.overrun_s:
            # every limit went unchecked and every command unchanged for that long (a swapped-out
            # process, an overloaded host): stop rather than go on half blind.  100 ms by default, the
            # period of the RTDE watchdog feelit arms
            raise _Abort("overrun", f"the control loop did not run for {gap * 1e-6:.0f} ms (limit "
                         f"{self.overrun_s * 1e3:.0f} ms, safety.overrun_s)")
        st = self.last_state if self.last_state is not None else self.arm.state()
        self.last_state = st
        if not SafetyMode(st.safety_mode).allows_motion:
            raise _Abort("protective_stop", f"arm safety mode {SafetyMode(st.safety_mode).name}")
        if st.guard_state == GuardState.TRIPPED:
            fn = float(np.linalg.norm(st.tcp_wrench[:3])) if st.tcp_wrench is not None else math.nan
            raise _Abort("controller_guard", f"the controller's force guard halted the program (the arm's TCP "
                         f"force read {fn:.0f} N; feelit uploads safety.controller_force_ceiling_n = "
                         f"{self.cfg.safety.controller_force_ceiling_n:g} N); the arm stays where it stopped")
        err = self.ft.error
        if err is not None and not self.sensor_blind:
            raise _Abort("sensor_error", f"force-torque sensor failed: {err}")
        if self.sensor_blind and self.arm_force_ref is not None and st.tcp_wrench is not None:
            # backing off without the sensor: the arm's own force is the only force watched
            ref, w = self.arm_force_ref, st.tcp_wrench
            arm_n = math.sqrt((w[0] - ref[0]) ** 2 + (w[1] - ref[1]) ** 2 + (w[2] - ref[2]) ** 2)
            if arm_n > self.cfg.safety.max_normal_force_n:
                raise _Abort("over_force", f"the arm feels {arm_n:.1f} N during the blind back-off")
        if self.monitor_stale:
            last = self.last_ft_ns
            ref = self.t_start if last is None else last
            if (now - ref) * 1e-9 > self.cfg.safety.ft_stale_s:
                raise _Abort("stale_ft", f"no force-torque sample for {(now - ref) * 1e-6:.0f} ms "
                             f"(limit {self.cfg.safety.ft_stale_s * 1e3:.0f} ms)")
        arm_age_s = (now - st.host_ns) * 1e-9
        if self.monitor_stale and arm_age_s > self.arm_stale_s:
            raise _Abort("stale_arm", f"no arm state for {arm_age_s * 1e3:.0f} ms (limit {self.arm_stale_s * 1e3:.0f} ms)")
        pos = np.array(st.tcp_pose[:3])
        if np.any(pos < self.lo) or np.any(pos > self.hi):  # always, the abort retract included
            raise _Abort("workspace", f"TCP {np.round(pos, 4).tolist()} m left the workspace box")
        if now > self.deadline:
            raise _Abort("timeout", f"probe exceeded safety.max_duration_s {self.cfg.safety.max_duration_s} s")
        if ws:
            self.check_forces(ws, st)
        # twice the contact threshold: the descent accelerates and the noisiest sensors (the arm's own,
        # ~1.5 N) must not trip it; a real early contact rises far past it within a few mm
        if self.guard_contact and self.fn >= 2.0 * self.cfg.contact.threshold_n:
            raise _Abort("early_contact", f"contact ({self.fn:.1f} N) during the fast descent, before the "
                         f"search: the surface is higher than expected")
        if self.guard_depth:
            depth = float((self.p_target - pos) @ self.n)
            if depth > self.cfg.safety.max_travel_mm * _MM:
                raise _Abort("over_travel", f"TCP {depth * 1e3:.1f} mm below the expected surface in force mode "
                             f"(limit {self.cfg.safety.max_travel_mm:g} mm): the surface gave way or ended")
        if self.slide_start is not None:
            self.travel = float((pos - self.slide_start) @ self.t1)
        if self.status_cb is not None:
            status = ProbeStatus(self.phase, now, self.fn, self.ft_mag, self.travel * 1e3, tuple(st.tcp_pose))
            if self.aborting:  # a failing display must not stop the retract
                try:
                    self.status_cb(status)
                except Exception:
                    _logger.exception("status callback failed during the abort retract")
            else:
                self.status_cb(status)

    def check_forces(self, ws: Sequence[WrenchSample], st: ArmState) -> None:
        s = self.cfg.safety
        if self.bias is None:
            w = np.array([x.wrench() for x in ws])
            # before the tare only changes can be judged: the first sample is the reference
            if self.pre_bias_ref is None:
                self.pre_bias_ref = w[0].copy()
            dev = float(np.linalg.norm(w[:, :3] - self.pre_bias_ref[:3], axis=1).max())
            if self.monitor_forces and dev > s.max_normal_force_n:
                raise _Abort("over_force", f"force changed by {dev:.1f} N before the tare "
                             f"(limit {s.max_normal_force_n:g} N)")
            return
        if self.cfg.tool.sensor_frame == "tool":
            rv = tuple(st.tcp_pose[3:])
            if rv != self._R_key:  # the orientation rarely changes: cache its matrix
                self._R_key = rv
                self._R = Rotation.from_rotvec(rv).as_matrix() @ self.R_sensor_tcp
        # base-frame force = R (f - bias); fn = n . that = (R^T n) . (f - bias): a few samples per period,
        # plain Python beats numpy's per-call overhead here
        a0, a1, a2 = (self._R.T @ self.n).tolist()
        b0, b1, b2 = self.bias[:3].tolist()
        fn_l, ft_l = [], []
        for s_ in ws:
            x, y, z = s_.force_n
            x, y, z = x - b0, y - b1, z - b2
            fn_i = a0 * x + a1 * y + a2 * z
            fn_l.append(fn_i)
            ft_l.append(math.sqrt(max(x * x + y * y + z * z - fn_i * fn_i, 0.0)))
        # smoothed for decisions (contact, settle): first-order low-pass, 20 ms time constant
        m_fn, m_ft = sum(fn_l) / len(fn_l), sum(ft_l) / len(ft_l)
        if math.isnan(self.fn):
            self.fn, self.ft_mag = m_fn, m_ft
        else:
            a = min(1.0, self.period / 0.02)
            self.fn += a * (m_fn - self.fn)
            self.ft_mag += a * (m_ft - self.ft_mag)
        if not self.monitor_forces:
            return
        for s_ in ws:
            if s_.status & (WrenchStatus.SATURATED | 0x3F):
                raise _Abort("over_force", f"the force-torque sensor reports overload/saturation ({s_.status!r})")
        # both signs: a sensor mounted or signed the other way must not disable the limit
        fn_abs = max(abs(v) for v in fn_l)
        if fn_abs > s.max_normal_force_n:
            raise _Abort("over_force", f"normal force {fn_abs:.1f} N (magnitude) above {s.max_normal_force_n:g} N")
        if max(ft_l) > s.max_tangential_force_n:
            raise _Abort("over_force", f"tangential force {max(ft_l):.1f} N above {s.max_tangential_force_n:g} N")
        ref = self.arm_force_ref
        if ref is not None and st.tcp_wrench is not None:
            # plausibility: the arm's own estimate of the contact force (its change since the tare)
            # against the sensor's; a sensor that streams but does not see the contact is caught here
            dx, dy, dz = st.tcp_wrench[0] - ref[0], st.tcp_wrench[1] - ref[1], st.tcp_wrench[2] - ref[2]
            arm_n = math.sqrt(dx * dx + dy * dy + dz * dz)
            sensor_n = math.sqrt(fn_l[-1] * fn_l[-1] + ft_l[-1] * ft_l[-1])
            if arm_n - sensor_n > s.max_force_mismatch_n:
                raise _Abort("sensor_mismatch", f"the arm feels {arm_n:.1f} N, the force-torque sensor "
                             f"{sensor_n:.1f} N (limit {s.max_force_mismatch_n:g} N apart): the sensor does not "
                             f"see the contact")

    def wait(self, seconds: float) -> None:
        end = self.clock.monotonic_ns() + int(seconds * 1e9)
        while self.clock.monotonic_ns() < end:
            self.tick()

    def move_to(self, pose: Sequence[float], speed_mm_s: float, accel_mm_s2: float, what: str) -> None:
        """Asynchronous moveL, monitored every period, until at the pose and steady."""
        target = np.array(pose[:3])
        dist = float(np.linalg.norm(target - np.array(self.arm.state().tcp_pose[:3])))
        self.tick(sleep=False)  # whatever command or work came before, the limits are checked before this one
        self.arm.move_linear(tuple(pose), speed_mm_s * _MM, accel_mm_s2 * _MM, asynchronous=True)  # type: ignore[arg-type]
        limit = self.clock.monotonic_ns() + int((2.0 * dist / (speed_mm_s * _MM) + 2 * speed_mm_s / accel_mm_s2 + 2.0) * 1e9)
        while True:
            self.tick()
            st = self.last_state
            assert st is not None
            if float(np.linalg.norm(np.array(st.tcp_pose[:3]) - target)) < 1e-4 and _at_rest(st):
                return
            if self.clock.monotonic_ns() > limit:
                raise _Abort("timeout", f"{what}: move did not finish in time")

    def wait_steady(self, timeout_s: float, what: str) -> None:
        limit = self.clock.monotonic_ns() + int(timeout_s * 1e9)
        rest = 0
        while True:
            self.tick()
            st = self.last_state
            # from the state stream, not Arm.is_steady(): no command round trip, and ur_rtde
            # refuses commands while an asynchronous move runs
            rest = rest + 1 if st is not None and _at_rest(st) else 0
            if rest >= 3:
                return
            if self.clock.monotonic_ns() > limit:
                raise _Abort("timeout", f"{what}: the arm did not come to rest")

    def tare_window(self, label: str) -> tuple[int, int]:
        self.wait(self.cfg.tare.settle_s)
        # samples already received belong before the window; the window is (start, end] in stamps
        a = self.enter("tare", label)
        self.wait(self.cfg.tare.duration_s)
        b = self.event("tare", "exit", label)
        return a, b

    def bias_from(self, win: tuple[int, int]) -> np.ndarray:
        # host stamps increase strictly (drivers.base): the window's samples by bisection, so that only
        # they are converted (the whole probe's list took ~8 ms at a phase change, unchecked)
        i, j = bisect.bisect_left(self.w_ns, win[0]), bisect.bisect_right(self.w_ns, win[1])
        if j <= i:
            raise _Abort("stale_ft", "no force-torque samples during the tare")
        return np.array(self.w_val[i:j]).mean(axis=0)

    def pose(self, p: np.ndarray) -> tuple[float, ...]:
        return (*map(float, p), *self.rot)

    def transit_vias(self, ap: np.ndarray) -> list[tuple[float, ...]]:
        """Via poses from where the TCP is to above the stand-off pose ``ap`` (base frame, m).

        A straight moveL between two targets passes a few cm above the table and sweeps through
        whatever stands between them; instead rise (keeping the tool's orientation) to
        ``transit_lift_mm`` above the higher of the two ends, cross over at that height (turning
        to the probing orientation), and let the approach descend."""
        lift = self.cfg.approach.transit_lift_mm * _MM
        here = self.arm.state().tcp_pose
        p = np.array(here[:3])
        if lift <= 0 or float(np.linalg.norm((ap - p)[:2])) < 5 * _MM:
            return []
        top = max(p[2], ap[2])
        z = max(top, min(top + lift, self.cfg.safety.workspace_max_m[2] - 10 * _MM))
        vias: list[tuple[float, ...]] = []
        if z > p[2] + 1e-4:
            vias.append((float(p[0]), float(p[1]), float(z), *map(float, here[3:6])))
        vias.append(self.pose(np.array([ap[0], ap[1], z])))
        return vias

    # ------------------------------------------------------------------ the sequence
    def run(self) -> tuple[tuple[tuple[int, int], ...], tuple[int, int]]:
        cfg, n, t1 = self.cfg, self.n, self.t1
        ap = self.p_target + n * cfg.approach.standoff_mm * _MM
        self.enter("approach", f"stand-off {cfg.approach.standoff_mm:g} mm above {list(self.target.point_m)}")
        for via in self.transit_vias(ap):
            self.move_to(via, cfg.approach.speed_mm_s, cfg.approach.accel_mm_s2, "transit")
        self.move_to(self.pose(ap), cfg.approach.speed_mm_s, cfg.approach.accel_mm_s2, "approach")
        self.event("approach", "exit")

        try:  # the arm's own force controller closes its loop on its built-in sensor: zero it at rest
            self.arm.zero_ft_sensor()
        except UnsupportedCommand as e:
            _logger.info("probe %d: the arm has no built-in F/T sensor to zero: %s", self.probe_id, e)
        pre = self.tare_window("before contact")
        self.bias = self.bias_from(pre)
        # the arm's own force at rest, out of contact: the plausibility check compares changes from it
        st_ref = self.last_state
        self.arm_force_ref = None if st_ref is None or st_ref.tcp_wrench is None else tuple(st_ref.tcp_wrench[:3])

        self.enter("contact", f"search at {cfg.contact.search_speed_mm_s:g} mm/s for {cfg.contact.threshold_n:g} N")
        start = self.p_target + n * cfg.approach.search_start_mm * _MM
        self.guard_contact = True
        self.move_to(self.pose(start), cfg.approach.speed_mm_s, cfg.approach.accel_mm_s2, "descent")
        self.guard_contact = False
        v = cfg.contact.search_speed_mm_s * _MM
        self.arm.speed_linear(tuple(-n * v) + (0.0, 0.0, 0.0), cfg.contact.search_accel_mm_s2 * _MM)  # type: ignore[arg-type]
        max_depth = (cfg.approach.search_start_mm + cfg.safety.max_travel_mm) * _MM
        while True:
            self.tick()
            if self.fn >= cfg.contact.threshold_n:
                break
            if self.fn <= -cfg.contact.threshold_n:
                raise _Abort("sensor_sign", f"pressing reads {self.fn:.1f} N along the normal: the sensor's sign or "
                             f"orientation (tool.sensor_rotvec_rad, tool.sensor_frame) is wrong")
            assert self.last_state is not None
            depth = float((start - np.array(self.last_state.tcp_pose[:3])) @ n)
            if depth >= max_depth:
                raise _Abort("no_contact", f"no contact within {cfg.safety.max_travel_mm:g} mm beyond the expected surface")
        self.arm.stop_linear(cfg.safety.stop_decel_mm_s2 * _MM)
        self.event("contact", "exit", f"contact at {self.fn:.2f} N")
        self.tick(sleep=False)

        F = cfg.load.target_force_n
        frame = _task_frame(self.p_target, n, t1, self.t2)
        dev = cfg.drag.deviation_limit_mm * _MM
        limits = (dev, dev, cfg.load.max_speed_mm_s * _MM, 0.17, 0.17, 0.17)
        selection = (0, 0, 1, 0, 0, 0)
        self.enter("preload", f"force mode to {F:g} N")
        self.guard_depth = True
        self.arm.force_mode(frame, selection, (0.0, 0.0, -F, 0.0, 0.0, 0.0), limits, ForceModeType.FRAME)  # type: ignore[arg-type]
        settled_since: int | None = None
        limit = self.clock.monotonic_ns() + int(cfg.load.timeout_s * 1e9)
        while True:
            self.tick()
            now = self.clock.monotonic_ns()
            if abs(self.fn - F) <= cfg.load.settle_tolerance * F:
                settled_since = now if settled_since is None else settled_since
                if (now - settled_since) * 1e-9 >= cfg.load.settle_s:
                    break
            else:
                settled_since = None
            if now > limit:
                raise _Abort("load_failed", f"normal force {self.fn:.2f} N did not settle at {F:g} N "
                             f"within {cfg.load.timeout_s:g} s")
        self.event("preload", "exit", f"Fn {self.fn:.2f} N")

        assert self.last_state is not None
        self.slide_start = np.array(self.last_state.tcp_pose[:3])
        vd = cfg.drag.speed_mm_s * _MM
        acc = cfg.drag.accel_mm_s2 * _MM
        d0 = self.enter("slide", f"{cfg.drag.length_mm:g} mm at {cfg.drag.speed_mm_s:g} mm/s")
        self.arm.speed_linear(tuple(t1 * vd) + (0.0, 0.0, 0.0), acc)  # type: ignore[arg-type]
        brake = vd * vd / (2 * acc)
        limit = self.clock.monotonic_ns() + int((2 * cfg.drag.length_mm / cfg.drag.speed_mm_s + 2.0) * 1e9)
        while self.travel < cfg.drag.length_mm * _MM - brake:
            self.tick()
            if self.clock.monotonic_ns() > limit:
                raise _Abort("timeout", "slide: the drag did not cover its length in time")
        self.arm.stop_linear(acc)
        self.wait_steady(2.0, "slide")
        d1 = self.event("slide", "exit", f"travel {self.travel * 1e3:.2f} mm")
        self.slide_start = None

        self.enter("unload")
        t0 = self.clock.monotonic_ns()
        F_end = cfg.retract.unload_force_n
        while True:
            frac = min(1.0, (self.clock.monotonic_ns() - t0) * 1e-9 / cfg.retract.unload_s)
            Fi = F + (F_end - F) * frac
            self.arm.force_mode(frame, selection, (0.0, 0.0, -Fi, 0.0, 0.0, 0.0), limits, ForceModeType.FRAME)  # type: ignore[arg-type]
            if frac >= 1.0:
                break
            self.tick()
        self.tick(sleep=False)
        self.arm.force_mode_stop()
        self.guard_depth = False
        self.event("unload", "exit")

        self.enter("retract")
        assert self.last_state is not None
        here = np.array(self.last_state.tcp_pose[:3])
        up = here + n * (cfg.approach.standoff_mm * _MM - float((here - self.p_target) @ n))
        self.move_to(self.pose(up), cfg.retract.speed_mm_s, cfg.retract.accel_mm_s2, "retract")
        self.move_to(self.pose(ap), cfg.retract.speed_mm_s, cfg.retract.accel_mm_s2, "return to approach pose")
        self.event("retract", "exit")
        tares = [pre]
        if cfg.tare.post_tare:
            tares.append(self.tare_window("after retract"))
        return tuple(tares), (d0, d1)

    # ------------------------------------------------------------------ abort handling
    def safe_stop(self) -> None:
        """Stop the motion, then leave force mode (the drag must not go on stiff, without compliance).
        Both steps always run: a second Ctrl-C during the first is re-raised after the second."""
        self.guard_contact = self.guard_depth = False
        interrupted: BaseException | None = None
        for name, fn in (("stop_linear", lambda: self.arm.stop_linear(self.cfg.safety.stop_decel_mm_s2 * _MM)),
                         ("force_mode_stop", self.arm.force_mode_stop)):
            try:
                fn()
            except DriverError as e:  # e.g. stopL refused during a protective stop: the arm is stopped anyway
                _logger.warning("probe abort: %s: %s", name, e)
            except KeyboardInterrupt as e:
                interrupted = e
            except Exception:
                _logger.exception("probe abort: %s failed", name)
        if interrupted is not None:
            raise interrupted

    def retract_after_abort(self, kind: str) -> bool:
        """Back off along the normal if that is safe; True if done."""
        if kind == "protective_stop":
            return False  # a person must clear it first; nothing moves until then
        if kind == "controller_guard":
            return False  # the controller ended the program: no command runs until a person restarts
        if kind == "stale_arm":
            return False  # a move that cannot be watched is not safe
        if kind == "workspace":
            return False  # moving on from outside the box is the operator's call
        try:
            st = self.arm.state()
            if not SafetyMode(st.safety_mode).allows_motion:
                return False
            self.aborting = True
            # the stop was already sent; after an over-force the contact may stay above the limit until
            # the arm has backed off, so forces are not watched from here (moving away, they only fall)
            self.monitor_forces = False
            self.monitor_stale = False
            speed = self.cfg.retract.speed_mm_s
            how = ""
            if kind in _SENSOR_ABORTS:
                # the sensor is dead, frozen or blind: back off slowly, watching the arm's own force
                self.sensor_blind = True
                speed = min(speed, BLIND_RETRACT_SPEED_MM_S)
                how = f" at {speed:g} mm/s without the force-torque sensor (the arm's own force watched)"
            self.enter("retract", f"after abort: {self.cfg.safety.abort_retract_mm:g} mm along the normal{how}")
            self.deadline = max(self.deadline, self.clock.monotonic_ns() + int(10e9))
            self.wait_steady(2.0, "abort stop")
            here = np.array(self.arm.state().tcp_pose[:3])
            up = here + self.n * self.cfg.safety.abort_retract_mm * _MM
            if np.any(up < self.lo) or np.any(up > self.hi):
                _logger.warning("probe %d: no retract: %s m is outside the workspace box", self.probe_id,
                                np.round(up, 4).tolist())
                return False
            self.move_to(self.pose(up), speed, self.cfg.retract.accel_mm_s2, "abort retract")
            return True
        except (Exception, KeyboardInterrupt) as e:  # a stop signal during the retract: just stop
            if isinstance(e, signals.StopSignal):
                self.stop_during_retract = e
                self.event("retract", "info", f"{e.name} during the back-off: stopped there")
            _logger.warning("probe %d: retract after abort failed: %s", self.probe_id, e)
            with signals.deferred(reraise=False):
                self.safe_stop()
            return False


def run_probe(arm: Arm, ft: ForceTorqueSensor, config: ProbeConfig, target: Target | Sequence[float] | None = None,
              *, clock: Clock | None = None, options: RunOptions | None = None, **option_kw: Any) -> ProbeResult:
    """Run one probe and return its :class:`ProbeResult`.

    ``target``: a :class:`Target`, a point (x, y, z m, normal +z) or None (the config's).
    The config and target are validated first: ValueError before anything moves.
    ``options``: a :class:`RunOptions` (the log, the probe id, the status callback, ...); its
    fields may also be given as keywords (``log=..., probe_id=3``). The log gets the events,
    the result, the friction samples and the probe record (:mod:`probe.record`), and the
    streams when ``log_streams``. ``clock``: defaults to the arm's. The arm and sensor must be
    connected/started.
    Raises :class:`ProbeInterrupted` on Ctrl-C (after stopping the arm), DriverError if the
    arm is not ready before the start; every other failure is an abort in the result.
    """
    if target is None:
        tgt = config.target_default()
    elif isinstance(target, Target):
        tgt = target
    else:
        tgt = Target(tuple(target))  # type: ignore[arg-type]
    tgt = config.validate(tgt)
    opts = options if options is not None else RunOptions()
    if option_kw:
        opts = dataclasses.replace(opts, **option_kw)  # TypeError on an unknown keyword
    log, probe_id = opts.log, opts.probe_id
    clk = clock if clock is not None else arm.clock
    arm.check_ready()
    r = _Runner(arm, ft, config, tgt, clk, opts)
    abort: AbortReason | None = None
    windows: tuple[tuple[tuple[int, int], ...], tuple[int, int]] | None = None
    stop: signals.StopSignal | None = None
    with contextlib.ExitStack() as stack:
        _enter_monitor(stack, r)
        cpu0, wall0 = realtime.thread_cpu_s(), time.monotonic()
        factor = real_time_factor(clk)
        if factor is not None:
            r.sched = stack.enter_context(contextlib.closing(realtime.ThreadSchedStat()))
            if r.sched.available:
                r.causes = realtime.GapCauses(r.period / factor)
        r.deadline = r.t_start + int(config.safety.max_duration_s * 1e9)
        r.last_state = arm.state()
        try:
            try:
                windows = r.run()
            finally:
                # whatever happened, force mode is never left on (the motion is stopped first)
                if arm.in_force_mode:
                    with signals.deferred(reraise=False):
                        r.safe_stop()
        except BaseException as e:
            # stop, leave force mode and record why, with further stop signals held until recorded
            with signals.deferred(reraise=False):
                r.safe_stop()
                if isinstance(e, _Abort):
                    kind, detail = e.kind, e.detail
                elif isinstance(e, signals.StopSignal):
                    kind, detail, stop = "interrupted", e.description, e
                elif isinstance(e, KeyboardInterrupt):
                    kind, detail, stop = "interrupted", "operator interrupt (Ctrl-C)", signals.StopSignal(2)
                elif isinstance(e, ProtectiveStop):
                    kind, detail = "protective_stop", str(e)
                elif isinstance(e, ConnectionLost):
                    kind, detail = "error", f"connection lost: {e}"
                elif isinstance(e, DriverError):
                    kind, detail = "error", f"{type(e).__name__}: {e}"
                elif isinstance(e, Exception):
                    _logger.exception("probe %d failed", probe_id)
                    kind, detail = "error", f"{type(e).__name__}: {e}"
                else:
                    raise
                phase = r.phase
                t_abort = r.event(phase, "abort", f"{kind}: {detail}")
            second = signals.take_pending()
            if second is not None:
                # a second stop signal while stopping: the operator wants it to stop, not back off
                r.event(phase, "info", f"{signal.Signals(second).name} during the stop: no back-off")
                stop = stop or signals.StopSignal(second)
                retracted = False
            else:
                retracted = r.retract_after_abort(kind)
                stop = stop or r.stop_during_retract
            if retracted:
                r.event("retract", "exit", "after abort")
            abort = AbortReason(kind, detail, phase, t_abort, retracted)
        finally:
            with signals.deferred(reraise=False):
                if arm.in_force_mode:
                    r.safe_stop()
                try:
                    r.drain()
                except Exception:
                    _logger.exception("final drain failed")

        # the result and its record are written whatever signal comes now (it is raised after)
        with signals.deferred(reraise=False):
            friction: FrictionResult | None = None
            data: ProbeData | None = None
            if abort is None and windows is not None:
                tares, drag = windows
                t_end = min(r.w_ns[-1] if r.w_ns else r.t_start, r.a_ns[-1] if r.a_ns else r.t_start)
                data = _arrays(r, (r.t_start, t_end), tares, drag)
                friction = extract_friction(data, config, tgt, force=opts.force)
            loop = LoopStats(r.ticks, r.late_ticks, r.max_gap_ns * 1e-6, _gap_quantile(r.gap_hist, 0.5),
                             _gap_quantile(r.gap_hist, 0.99),
                             realtime.cpu_share(cpu0, realtime.thread_cpu_s(), time.monotonic() - wall0),
                             {} if r.causes is None else r.causes.summary_ms())
            # a missed deadline now and then is normal on a desktop OS; many of them mean an overloaded host
            (_logger.warning if r.late_ticks > 0.01 * max(r.ticks, 1) else _logger.debug)(
                "probe %d control loop: %s", probe_id, loop.summary())
            result = ProbeResult(probe_id, tgt, config, friction, tuple(r.events), abort, data, loop)
            if log is not None:
                _log_result(log, result, opts, clk.monotonic_ns())
        late = signals.take_pending()
        if stop is None and late is not None:
            stop = signals.StopSignal(late)
    if stop is not None:
        raise ProbeInterrupted(result, stop.signum)
    return result


#: the probe id of :func:`run_moves`' events: the largest ``ProbeEvent.probe_id`` (uint32), never a probe's
MOVES_EVENT_ID = 2**32 - 1


@dataclass(frozen=True)
class MovesResult:
    """What :func:`run_moves` did: ``reached[k]`` = ``(t_at_rest_ns, t_leave_ns)`` of each pose reached
    (clock of the arm), the abort (None: every pose reached), the events, and the stop signal
    that ended it (None: none; the caller exits as for an interrupted probe)."""

    reached: tuple[tuple[int, int], ...]
    abort: AbortReason | None
    events: tuple[EventRecord, ...]
    signum: int | None = None


def run_moves(arm: Arm, ft: ForceTorqueSensor, config: ProbeConfig, poses: Sequence[Sequence[float]], *,
              dwell: Callable[[int, int], bool] | None = None, dwell_timeout_s: float = 10.0,
              clock: Clock | None = None, log: ProbeLog | None = None, move_id: int = MOVES_EVENT_ID,
              what: str = "view") -> MovesResult:
    """Move the arm through ``poses`` (UR poses, base frame, m and rad) under the probe's monitor.

    Each ``moveL`` (``approach.speed_mm_s`` / ``accel_mm_s2``) is asynchronous and watched every
    ``safety.control_period_s`` by the very checks of a probe (:meth:`_Runner.tick`): stale F/T
    or arm streams, the loop's overrun, the arm's safety mode, the TCP in the workspace box, the
    time limit (``safety.max_duration_s`` per move), stop signals, and the force: nothing may touch
    a tool moving through free space, so a change of the sensor's force by more than
    ``safety.max_normal_force_n`` since the first sample aborts ``over_force`` (the tool's weight
    turning with it changes it by at most twice its weight). At each pose, once at rest, the
    monitor goes on ticking and ``dwell(k, t_at_rest_ns)`` is called every period until it
    returns True (e.g. a camera frame taken after ``t_at_rest_ns`` has arrived; never blocking),
    for at most ``dwell_timeout_s`` (abort ``timeout``). Any abort stops the arm at once
    (``stopL``) with no back-off (the moves are in free space: moving on is the operator's call)
    and is logged as a ``ProbeEvent`` of probe id ``move_id`` (:data:`MOVES_EVENT_ID`: not a probe's).
    """
    if not poses:
        raise ValueError("run_moves: no pose")
    for k, p in enumerate(poses):
        if len(p) != 6 or not all(math.isfinite(float(v)) for v in p):
            raise ValueError(f"run_moves: {what} {k}: expected 6 finite numbers (x, y, z, rx, ry, rz), got {p!r}")
    clk = clock if clock is not None else arm.clock
    arm.check_ready()
    r = _Runner(arm, ft, config, Target(tuple(float(v) for v in poses[0][:3])), clk,  # type: ignore[arg-type]
                RunOptions(log=log, probe_id=move_id, log_streams=False))
    c = config.approach
    reached: list[tuple[int, int]] = []
    abort: AbortReason | None = None
    signum: int | None = None
    with contextlib.ExitStack() as stack:
        # the same real-time hygiene as a probe: with the collector running, a demo's look once stopped on
        # stale_ft ("no force-torque sample for 203 ms"), as a collection of a client's heap (open3d, a
        # map) holds the F/T reader
        _enter_monitor(stack, r)
        r.last_state = arm.state()
        try:
            for k, pose in enumerate(poses):
                r.deadline = clk.monotonic_ns() + int(config.safety.max_duration_s * 1e9)
                r.enter(what, f"{what} {k} of {len(poses)}: TCP {[round(float(v), 4) for v in pose]}")
                r.move_to(tuple(float(v) for v in pose), c.speed_mm_s, c.accel_mm_s2, f"{what} {k}")
                t_rest = clk.monotonic_ns()
                limit = t_rest + int(dwell_timeout_s * 1e9)
                while dwell is not None and not dwell(k, t_rest):
                    r.tick()
                    if clk.monotonic_ns() > limit:
                        raise _Abort("timeout", f"{what} {k}: nothing to take within {dwell_timeout_s:g} s at rest")
                reached.append((t_rest, clk.monotonic_ns()))
                r.event(what, "exit", f"{what} {k}")
        except BaseException as e:
            with signals.deferred(reraise=False):
                r.safe_stop()
                if isinstance(e, _Abort):
                    kind, detail = e.kind, e.detail
                elif isinstance(e, KeyboardInterrupt):
                    sig = e.signum if isinstance(e, signals.StopSignal) else 2
                    kind, detail, signum = "interrupted", signal.Signals(sig).name, sig
                elif isinstance(e, Exception):
                    kind, detail = "error", f"{type(e).__name__}: {e}"
                else:
                    raise
                t = r.event(r.phase, "abort", f"{kind}: {detail}")
                abort = AbortReason(kind, detail, r.phase, t, False)
            late = signals.take_pending()
            signum = signum if signum is not None else late
    return MovesResult(tuple(reached), abort, tuple(r.events), signum)


def _arrays(r: _Runner, window: tuple[int, int], tares: tuple[tuple[int, int], ...],
            drag: tuple[int, int]) -> ProbeData:
    wn = np.array(r.w_ns, np.int64)
    an = np.array(r.a_ns, np.int64)
    mw = np.flatnonzero((wn >= window[0]) & (wn <= window[1]))
    ma = np.flatnonzero((an >= window[0]) & (an <= window[1]))
    wseq = np.array(r.w_seq, np.int64)[mw]
    aseq = np.array(r.a_seq, np.int64)[ma]
    return ProbeData(
        wrench_ns=wn[mw], wrench=np.array(r.w_val, np.float64).reshape(-1, 6)[mw],
        wrench_status=np.array(r.w_st, np.uint32)[mw], pose_ns=an[ma],
        position_m=np.array(r.a_pos, np.float64).reshape(-1, 3)[ma],
        orientation_xyzw=np.array(r.a_quat, np.float64).reshape(-1, 4)[ma],
        tare_windows_ns=tares, drag_window_ns=drag, window_ns=window,
        wrench_seq=(int(wseq[0]), int(wseq[-1])) if len(wseq) else None,
        arm_seq=(int(aseq[0]), int(aseq[-1])) if len(aseq) else None)


def _enter_monitor(stack: contextlib.ExitStack, r: "_Runner") -> None:
    """What a monitored run holds while it runs (a probe, a series of moves): SIGINT, SIGTERM and
    SIGHUP as one recorded way to end, the collector paused and the real-time priority
    (:mod:`probe.realtime`), both stream subscriptions, and a fresh F/T sample to start from;
    then ``r.t_start``."""
    s = r.cfg.safety
    stack.enter_context(signals.stop_signals())
    stack.enter_context(realtime.quiet_gc(s.pause_gc))
    stack.enter_context(realtime.rt_thread(s.rt_priority))
    r.ft_sub = stack.enter_context(r.ft.subscribe(maxsize=1_000_000))  # type: ignore[attr-defined]
    r.arm_sub = stack.enter_context(r.arm.subscribe(maxsize=1_000_000))  # type: ignore[attr-defined]
    _await_fresh_sample(r.ft, r.clock, s.ft_stale_s)
    r.t_start = r.clock.monotonic_ns()


def _await_fresh_sample(ft: ForceTorqueSensor, clk: Clock, stale_s: float) -> None:
    """Before the first check: a sample younger than the staleness limit. The collection that
    ``quiet_gc`` runs at the start holds every thread of this process (up to ~0.1 s), the sensor's
    reader among them; its samples are stamped when the interface received them, so the monitor's
    first look would otherwise see the reader's backlog as a stale sensor. Waits at most
    ``stale_s``; a sensor that sends nothing is then the monitor's ``stale_ft``, as always."""
    s = ft.latest()
    if s is None or clk.monotonic_ns() - s.host_ns < stale_s * 1e9:
        return  # fresh, or no sample yet (the monitor's start-up handles a sensor not yet streaming)
    try:
        ft.wait_for_sample(s.seq, stale_s)
    except DriverError:
        pass


def _log_result(slog: ProbeLog, res: ProbeResult, opts: RunOptions, now_ns: int) -> None:
    """The probe record (:mod:`probe.record`): metadata, the friction trace, the result message."""
    loop = None if res.loop is None else (res.loop.ticks, res.loop.late_ticks, res.loop.max_gap_ms,
                                          res.loop.p50_gap_ms, res.loop.p99_gap_ms, res.loop.thread_cpu_pct,
                                          res.loop.gap_causes_ms)
    aborted = "" if res.abort is None else f"{res.abort.kind}: {res.abort.detail}"
    slog.add_metadata(f"{METADATA_PREFIX}{res.probe_id}",
                      probe_metadata(res.probe_id, res.config, res.target, force=opts.force, aborted=aborted,
                                     data=res.data, wrench_topic=opts.wrench_topic, loop=loop))
    f = res.friction
    if f is None:
        return
    write_friction_samples(slog, res.probe_id, f)
    slog.write(RESULT_TOPIC, result_message(res.probe_id, res.target, f, now_ns), now_ns)
