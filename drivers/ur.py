"""Universal Robots arm (e-Series and CB3) over ``ur_rtde``: :class:`URArm`, :class:`URForceTorqueSensor`.

The only module of feelit that imports ``rtde_receive`` / ``rtde_control`` /
``dashboard_client`` (SDU Robotics ``ur_rtde``, tested with 1.6.5).

Documents followed
------------------
* Universal Robots, *Real-Time Data Exchange (RTDE) Guide*
  (https://docs.universal-robots.com/tutorials/communication-protocol-tutorials/rtde-guide.html):
  "if the controller lacks computational resources, it will skip some output packages
  and only send the most recent data" -- hence drops are counted, not assumed away;
  output rate 500 Hz on e-Series, 125 Hz on CB3; ``timestamp`` is controller time in
  seconds; ``robot_mode`` / ``safety_mode`` tables (see :mod:`drivers.types`);
  ``actual_TCP_force`` is the TCP wrench in the base frame.
* ur_rtde documentation (https://sdurobotics.gitlab.io/ur_rtde/, linked from
  https://pypi.org/project/ur-rtde/), "API reference" (``RTDEReceiveInterface``,
  ``RTDEControlInterface``, ``DashboardClient``) and "Installation / Real robot":
  remote control must be enabled on PolyScope >= 5.6 or ``RTDEControlInterface``
  refuses with "Please enable remote control on the robot!"; the control interface
  uploads its own control script on port 30003 and talks to it through RTDE
  registers, so a program running on the pendant is stopped; ``moveL(pose, speed,
  acceleration, asynchronous)``, ``speedL(xd, acceleration, time)``,
  ``forceMode(task_frame, selection_vector, wrench, type, limits)``,
  ``moveUntilContact(xd, direction, acceleration)``, ``getAsyncOperationProgress()``
  (< 0 when no asynchronous operation runs); the client side of the register
  handshake as in ``src/rtde_control_interface.cpp`` (``sendCommand``: wait for
  "ready", send, wait for "done" while checking ``safety_status_bits``; read via the
  fork ``medra-ai/ur_rtde`` of sdurobotics/ur_rtde).
* Remote-control setting: Universal Robots ROS 2 driver, ``doc/installation/robot_setup.rst``
  ("Settings > System > Remote control", then toggle local/remote top right).
* URScript manual (``force_mode``, ``speedl``, ``stopl``): tool speed limit
  (3 m/s per ur_rtde's ``UR_TOOL_VELOCITY_MAX``) and acceleration limit.

Behaviour
---------
* State: a poller thread reads ``RTDEReceiveInterface`` and publishes one
  :class:`~drivers.types.ArmState` per controller sample, deduplicated by the RTDE
  ``timestamp`` (the receive interface only keeps the latest sample, so the poller
  checks about every 0.25 ms; the fields of one state are re-read if a new sample
  arrived in between).  ``host_ns`` comes from the given clock.
* Errors are typed, never silent zeros: nothing listening -> ``DeviceNotFound``;
  not in remote control / powered off / brakes locked -> ``ArmNotReady``; safety
  stop -> ``ProtectiveStop`` (with the safety mode); stream gone or socket closed
  -> ``ConnectionLost`` (then every call raises it; reconnecting means a new
  ``URArm``; ur_rtde's own silent reconnect is not relied upon).
* GIL: ur_rtde's Python constructors keep the GIL while they connect, so a mock
  controller must not be served by threads of the same process
  (``mock_hw.ur_controller.MockURController`` forks for that reason).  Motion calls
  release it, so the poller keeps publishing during a synchronous ``moveL``.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any, Sequence

from .base import Arm, ForceModeType, ForceTorqueSensor, RawWrench, Subscription, _Fanout
from .clock import Clock, MonotonicClock
from .errors import (ArmNotReady, ConnectionLost, DeviceNotFound, DeviceTimeout, DriverError, ProtectiveStop,
                     SpecError)
from .types import ArmState, DeviceInfo, GuardState, RobotMode, SafetyMode, SensorHealth, Vec3, Vec6
from .ur_guard import GUARD_REGISTER, control_script_path, guarded_control_script

__all__ = ["URArm", "URForceTorqueSensor", "parse_ur_spec", "inspect_arm", "ArmReport", "RTDE_PORT",
           "DASHBOARD_PORT"]

log = logging.getLogger(__name__)

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
#: ur_rtde's range checks (rtde_control_interface.h: UR_TOOL_VELOCITY_MAX, UR_TOOL_ACCELERATION_MAX)
TOOL_SPEED_MAX_M_S = 3.0
TOOL_ACCEL_MAX_M_S2 = 150.0
#: how long :meth:`URArm.stop` waits for the controller to take one command (s): a controller that is
#: there takes it within a few cycles (ms); one that is gone leaves ur_rtde reconnecting inside the call
STOP_TIMEOUT_S = 1.0
#: the receive interface keeps only its latest sample: after one arrives the poller sleeps
#: _QUIET_FRACTION of the stream period, then polls every _POLL_S for the next one
_POLL_S = 0.0002
_QUIET_FRACTION = 0.5
_STATE_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_TCP_speed", "actual_q", "actual_qd",
                    "actual_TCP_force", "robot_mode", "safety_mode", "safety_status_bits", "runtime_state",
                    "robot_status_bits", f"output_int_register_{GUARD_REGISTER}"]
_RUNTIME_PLAYING = 2


def _not_commandable(s: ArmState, what: str) -> DriverError | None:
    """Why the arm in state ``s`` cannot execute ``what`` (a protective stop, a robot mode other
    than RUNNING, the control script not running; the guard's halt named), or None."""
    if not s.safety_mode.allows_motion:
        return ProtectiveStop(f"{what} aborted: UR safety mode {s.safety_mode.name}", safety_mode=int(s.safety_mode))
    if s.robot_mode != RobotMode.RUNNING:
        return ArmNotReady(f"{what} failed: UR robot mode {s.robot_mode.name}")
    if not s.program_running:
        why = (" (halted by the controller-side force guard)" if s.guard_state == GuardState.TRIPPED else "")
        return ArmNotReady(f"{what} failed: ur_rtde's control script is not running{why}")
    return None


def parse_ur_spec(spec: str) -> str:
    """Host of a ``ur:<host>`` device spec (e.g. ``ur:192.168.1.10``, ``ur:127.0.0.3``)."""
    if not spec.startswith("ur:"):
        raise SpecError(f"UR spec must look like 'ur:<host>', got {spec!r}")
    host = spec[3:].strip()
    if not host or any(c in host for c in " /@,"):
        raise SpecError(f"UR spec {spec!r}: host part {host!r} is not a host name or IPv4 address")
    return host


def _probe_port(host: str, port: int, timeout_s: float) -> None:
    """Fail fast with DeviceNotFound when nothing listens (ur_rtde would block or print and throw)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as e:
        what = {RTDE_PORT: "RTDE", DASHBOARD_PORT: "dashboard server"}.get(port, "port")
        raise DeviceNotFound(f"no UR controller answers at {host}:{port} ({what}: {e.strerror or e}): check the "
                             f"address, that the robot is powered on and on this host's network (ping {host}), and "
                             f"that no firewall blocks ports {RTDE_PORT}, {DASHBOARD_PORT} and 30003") from e


def _vec(name: str, v: Sequence[float], n: int = 6) -> list[float]:
    out = [float(x) for x in v]
    if len(out) != n or not all(math.isfinite(x) for x in out):
        raise ValueError(f"{name} must be {n} finite numbers, got {list(v)!r}")
    return out


def _positive(name: str, v: float, hi: float) -> float:
    v = float(v)
    if not (0.0 < v <= hi):
        raise ValueError(f"{name} must be in (0, {hi}], got {v}")
    return v


def _import_rtde() -> tuple[Any, Any, Any]:
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError as e:  # pragma: no cover - ur-rtde is a dependency
        raise DriverError(f"ur_rtde is not installed ({e}); pip install ur-rtde") from e
    return rtde_receive, rtde_control, dashboard_client


class _StatePoller:
    """Reads one RTDEReceiveInterface and turns each new controller sample into an ArmState."""

    def __init__(self, receive: Any, clock: Clock, stale_after_s: float, name: str,
                 period_s: float = 0.002, rt_priority: int = 0) -> None:
        self.r = receive
        self.rt_priority = rt_priority
        self.quiet_s = _QUIET_FRACTION * period_s
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.fan: _Fanout[ArmState] = _Fanout()
        self.latest: ArmState | None = None
        self.error: DriverError | None = None
        self.seq = 0
        self.gaps = 0
        self.samples = 0
        #: the controller's output period: the nominal one (500 Hz e-Series, 125 Hz CB3) until a shorter
        #: step is seen; learning it from the first steps undercounted drops when those were already gaps
        self.period_s = period_s
        self.cpu_s = 0.0  #: CPU time of the poller thread (its own work plus the getter calls)
        self._cv = threading.Condition()
        self._running = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread_native_id: int | None = None

    def start(self) -> None:
        self._running.set()
        self._thread.start()

    def stop(self) -> None:
        self._running.clear()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _read_state(self, ts: float) -> ArmState | None:
        r = self.r
        for _ in range(3):
            pose = r.getActualTCPPose()
            speed = r.getActualTCPSpeed()
            q = r.getActualQ()
            qd = r.getActualQd()
            force = r.getActualTCPForce()
            rmode = r.getRobotMode()
            smode = r.getSafetyMode()
            runtime = r.getRuntimeState()
            guard = r.getOutputIntRegister(GUARD_REGISTER)
            if r.getTimestamp() == ts:  # nothing newer arrived while reading: one consistent sample
                break
            ts = r.getTimestamp()
        else:
            return None  # no consistent read (the next sample's timestamp gap counts any loss)
        if len(pose) != 6:
            raise ConnectionLost("ur_rtde returned an empty state: the RTDE stream is not running")
        try:
            robot_mode = RobotMode(int(rmode))
        except ValueError:
            robot_mode = RobotMode.NO_CONTROLLER
        try:
            safety_mode = SafetyMode(int(smode))
        except ValueError:
            safety_mode = SafetyMode.UNDEFINED_SAFETY_MODE
        s = ArmState(self.clock.monotonic_ns(), self.seq, tuple(pose), tuple(speed), tuple(q),  # type: ignore[arg-type]
                     robot_mode, safety_mode, tcp_wrench=tuple(force), device_time_s=ts,  # type: ignore[arg-type]
                     joint_velocities_rad_s=tuple(qd), program_running=int(runtime) == _RUNTIME_PLAYING,  # type: ignore
                     guard_state=int(guard))
        return s

    def _run(self) -> None:
        self.thread_native_id = threading.get_native_id()
        if self.rt_priority > 0:
            try:  # Linux: applies to this thread only; needs CAP_SYS_NICE (or an rtprio limit)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            except (OSError, AttributeError) as e:
                log.warning("UR state poller: real-time priority %d not set: %s", self.rt_priority, e)
        t_cpu0 = time.thread_time()
        last_ts: float | None = None
        last_new = time.monotonic()
        try:
            get_ts = self.r.getTimestamp
            sleep = time.sleep
            while self._running.is_set():
                ts = get_ts()
                now = time.monotonic()
                if ts != last_ts and ts > 0.0:
                    s = self._read_state(ts)
                    if s is not None:
                        if last_ts is not None:
                            dt = (s.device_time_s or 0.0) - last_ts
                            if dt > 0:
                                if dt < self.period_s * 0.75 or self.period_s == math.inf:
                                    self.period_s = dt
                                elif dt > 1.5 * self.period_s:
                                    self.gaps += int(round(dt / self.period_s)) - 1
                        last_ts = s.device_time_s
                        self.seq += 1
                        self.samples += 1
                        self.latest = s
                        self.fan.publish(s)
                        with self._cv:
                            self._cv.notify_all()
                    last_new = now
                    quiet = self.quiet_s - (time.monotonic() - now)
                    if quiet > 0:
                        sleep(quiet)
                        continue
                elif now - last_new > 0.02:
                    # quiet for 10 periods: only now pay for the connection check
                    if not self.r.isConnected():
                        raise ConnectionLost("RTDE connection to the UR controller closed")
                    if now - last_new > self.stale_after_s:
                        raise ConnectionLost(f"no RTDE sample from the UR controller for {now - last_new:.3f} s")
                sleep(_POLL_S)
        except DriverError as e:
            # no traceback kept: its frames would hold the receive interface (see _release)
            self.error = e.with_traceback(None)
            log.error("UR state poller stopped: %s", e)
        except Exception as e:  # ur_rtde raises RuntimeError when its socket breaks
            self.error = ConnectionLost(f"UR state stream failed: {e}")
            log.error("UR state poller stopped: %s", e)
        finally:
            get_ts = None  # noqa: F841 - drop the bound method (a reference to the receive interface)
            self.cpu_s = time.thread_time() - t_cpu0
            with self._cv:
                self._cv.notify_all()

    def wait(self, after_seq: int, timeout_s: float) -> ArmState:
        with self._cv:
            self._cv.wait_for(lambda: (self.latest is not None and self.latest.seq > after_seq)
                              or self.error is not None, timeout_s)
        if self.error is not None:
            raise self.error
        if self.latest is None or self.latest.seq <= after_seq:
            raise DeviceTimeout(f"no UR state sample within {timeout_s:.3f} s")
        return self.latest


class URArm(Arm):
    """A UR arm through ur_rtde: state stream, dashboard checks and the probe's motions.

    ``host``: controller address; ``clock``: host time source for ``host_ns`` and
    timed waits (default :class:`MonotonicClock`); ``frequency``: RTDE rate in Hz
    (default: 500 on e-Series, 125 on CB3, as ur_rtde chooses).
    ``stale_after_s`` (real seconds) without a new sample means the link is lost.
    ``watchdog_hz``: arm the controller's RTDE watchdog at this rate (controller time); the
    controlling loop must then call :meth:`heartbeat` while it watches a motion (the probe
    routine does, every control period). ``feelit probe`` on a real arm uses 10 Hz.
    ``controller_force_ceiling_n``: run :mod:`drivers.ur_guard`'s force ceiling on the
    controller (ur_rtde's control script with the guard thread, uploaded at connect); the
    guard's state is in every :attr:`ArmState.guard_state`. None: ur_rtde's script unchanged.
    """

    def __init__(self, host: str, clock: Clock | None = None, frequency: float = -1.0, *,
                 stale_after_s: float = 0.5, connect_timeout_s: float = 2.0, rt_priority: int = 0,
                 watchdog_hz: float | None = None, controller_force_ceiling_n: float | None = None) -> None:
        if not host:
            raise ValueError("URArm needs a host name or IP address")
        if frequency != -1.0 and not (0 < frequency <= 500):
            raise ValueError(f"RTDE frequency must be in (0, 500] Hz, got {frequency}")
        self.host = host
        self.clock: Clock = clock or MonotonicClock()
        self.frequency = float(frequency)
        self.stale_after_s = stale_after_s
        self.connect_timeout_s = connect_timeout_s
        #: SCHED_FIFO priority for ur_rtde's threads and the state poller (0: normal scheduling)
        self.rt_priority = int(rt_priority)
        self._r: Any = None
        self._c: Any = None
        self._db: Any = None
        self._poller: _StatePoller | None = None
        self._info: DeviceInfo | None = None
        self._in_force = False
        self._speeding = False
        self._speed_gen = 0
        self._cmd_lock = threading.RLock()
        self._closed = False
        #: why the control link is given up (a stop the controller did not take in time): every later
        #: command fails at once and close() calls nothing more on it
        self._link_dead: str | None = None
        self.polyscope_version: tuple[int, ...] = ()
        if watchdog_hz is not None and not (1.0 <= watchdog_hz <= 250.0):
            raise ValueError(f"watchdog_hz must be in [1, 250] Hz (or None), got {watchdog_hz}")
        #: the controller stops the program when no RTDE input arrives this often (None: no watchdog)
        self.watchdog_hz = watchdog_hz
        #: the controller-side force ceiling (N) of the uploaded script (None: no guard)
        self.controller_force_ceiling_n = controller_force_ceiling_n
        self._guard_script: str | None = None
        if controller_force_ceiling_n is not None:
            # built now, before any connection: a missing script file is bad set-up, not a device fault
            self._guard_script = guarded_control_script(control_script_path().read_text(encoding="utf-8"),
                                                        controller_force_ceiling_n)
        self._guard_dir: Any = None
        self._heartbeat_ns = 0
        self._last_cmd_ns = 0
        #: the controller's cycle (s): consecutive commands are spaced by two of them, see _space()
        self._cycle_s = 1.0 / 125.0
        self._blocking_call = False
        self._wd_stop = threading.Event()
        self._wd_thread: threading.Thread | None = None
        #: longest synchronous move (clock seconds) before DeviceTimeout
        self.move_timeout_s = 120.0

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> DeviceInfo:
        """Open dashboard, RTDE receive and control; raise typed errors if the arm cannot be commanded."""
        if self._info is not None:
            return self._info
        rtde_receive, rtde_control, dashboard_client = _import_rtde()
        _probe_port(self.host, RTDE_PORT, self.connect_timeout_s)
        _probe_port(self.host, DASHBOARD_PORT, self.connect_timeout_s)
        try:
            # no local reference to ur_rtde objects: if connect() raises, the traceback would keep
            # them alive until a garbage collection, whose destructor then holds the GIL ~0.5 s
            self._db = dashboard_client.DashboardClient(self.host)
            self._db.connect()
            version = self._db.polyscopeVersion()
            serial = self._db.getSerialNumber() if self._version_at_least(version, (5, 6)) else ""
            model = self._db.getRobotModel()
            remote = self._db.isInRemoteControl() if self._version_at_least(version, (5, 6)) else True
        except RuntimeError as e:
            self._teardown()
            raise ConnectionLost(f"the UR dashboard server at {self.host}:{DASHBOARD_PORT} accepted the connection "
                                 f"but did not answer ({e}): check that PolyScope has finished booting and that no "
                                 f"other client holds the dashboard") from e
        try:
            self._r = rtde_receive.RTDEReceiveInterface(self.host, self.frequency, _STATE_VARIABLES,
                                                        False, False, self.rt_priority)
        except RuntimeError as e:
            self._teardown()
            raise DeviceNotFound(f"RTDE receive interface to {self.host} failed: {e}") from e
        rate = self.frequency if self.frequency > 0 else (500.0 if self.polyscope_version[:1] >= (5,) else 125.0)
        self._cycle_s = 1.0 / rate
        self._poller = _StatePoller(self._r, self.clock, self.stale_after_s, f"ur-state-{self.host}",
                                    period_s=1.0 / rate, rt_priority=self.rt_priority)
        self._poller.start()
        try:
            first = self._poller.wait(-1, max(1.0, self.stale_after_s))
            if not remote:
                raise ArmNotReady(f"UR at {self.host} is in local control: enable remote control on the pendant "
                                  "(Settings > System > Remote Control) and switch the pendant to Remote")
            self._check_modes(first)
            try:
                self._c = rtde_control.RTDEControlInterface(
                    self.host, self.frequency, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT, 50002,
                    self.rt_priority)
            except RuntimeError as e:
                msg = str(e)
                if "remote control" in msg:
                    raise ArmNotReady(f"UR at {self.host} refused control: {msg}") from e
                raise ConnectionLost(f"RTDE control interface to {self.host} failed: {msg}") from e
            # the control interface returns once its own RTDE link saw the script running; wait
            # until the state stream shows it too, so that check_ready() right after is consistent
            deadline = time.monotonic() + 2.0
            s = self._poller.wait(-1, 1.0)
            while not s.program_running:
                if time.monotonic() > deadline:
                    raise ArmNotReady("ur_rtde's control script did not start on the controller")
                s = self._poller.wait(s.seq, 1.0)
            if self._guard_script is not None:
                self._upload_guarded_script()
        except BaseException:
            self._teardown()
            raise
        if self.watchdog_hz is not None:
            self._start_watchdog()
        self._info = DeviceInfo(kind="ur-arm", model=model.strip(), serial=serial.strip(), firmware=version.strip(),
                                address=f"ur:{self.host}", extra={"rtde_frequency_hz": f"{rate:g}",
                                                                  "ur_rtde": _ur_rtde_version()})
        log.info("connected to %s %s (%s) at %s", self._info.model, self._info.serial, self._info.firmware, self.host)
        return self._info

    def _version_at_least(self, version_text: str, want: tuple[int, int]) -> bool:
        import re

        m = re.search(r"(\d+)\.(\d+)\.(\d+)", version_text)
        if not m:
            raise DriverError(f"cannot parse PolyScope version {version_text!r}")
        self.polyscope_version = tuple(int(x) for x in m.groups())
        return self.polyscope_version[:2] >= want

    def _upload_guarded_script(self) -> None:
        """Replace ur_rtde's running control script by the same script with the force guard
        (``setCustomScriptFile`` stops the running one and uploads the file, pre-processed as
        ur_rtde's own), then wait until the guard reports ARMED in the state stream."""
        import tempfile

        self._guard_dir = tempfile.TemporaryDirectory(prefix="feelit-ur-guard-")
        path = Path(self._guard_dir.name) / "rtde_control_guarded.script"
        path.write_text(self._guard_script or "", encoding="utf-8")
        self._c.setCustomScriptFile(str(path))
        deadline = time.monotonic() + max(3.0, 2 * self.connect_timeout_s)
        s = self._poller.wait(-1, 1.0)
        while not (s.program_running and s.guard_state == GuardState.ARMED):
            if time.monotonic() > deadline:
                raise ArmNotReady(f"the controller-side force guard did not start on {self.host} (guard register "
                                  f"output_int_register_{GUARD_REGISTER} = {s.guard_state}, program running "
                                  f"{s.program_running}): check the controller log for a script error")
            s = self._poller.wait(s.seq, 1.0)
        # ur_rtde refuses every command while its own RTDE view still shows the program stopped
        # (sendCommand checks runtime_state), and that view can lag the state stream read above
        while not self._c.isProgramRunning():
            if time.monotonic() > deadline:
                raise ArmNotReady(f"ur_rtde does not see the guarded control script running on {self.host}")
            time.sleep(0.002)
        log.info("controller-side force guard armed on %s: the program halts above %.1f N of TCP force",
                 self.host, self.controller_force_ceiling_n)

    # ------------------------------------------------------------------ RTDE watchdog
    def _start_watchdog(self) -> None:
        """Arm ur_rtde's RTDE watchdog: the control script stops (motion and force mode end) when no
        input update arrives at ``watchdog_hz``. A thread kicks it while the arm is at rest, or while
        the controlling loop's :meth:`heartbeat` is fresh; so a client that hangs, crashes or loses
        the link mid-motion stops the arm within ``1/watchdog_hz`` s (URScript manual,
        ``rtde_set_watchdog``; ur_rtde ``setWatchdog``/``kickWatchdog``)."""
        with self._cmd_lock:
            if not self._c.setWatchdog(float(self.watchdog_hz)):
                raise ArmNotReady("the UR control script refused setWatchdog")
        self._heartbeat_ns = self.clock.monotonic_ns()
        self._wd_stop.clear()
        self._wd_thread = threading.Thread(target=self._kick_loop, name=f"ur-watchdog-{self.host}", daemon=True)
        self._wd_thread.start()

    def heartbeat(self) -> None:
        self._heartbeat_ns = self.clock.monotonic_ns()

    def _moving(self) -> bool:
        s = self._poller.latest if self._poller is not None else None
        return (self._speeding or self._in_force or self._blocking_call
                or (s is not None and max(abs(v) for v in s.tcp_speed) > 1e-4))

    def _kick_loop(self) -> None:
        # periods in clock time (the controller's time; a ScaledClock runs the mock faster)
        hz = float(self.watchdog_hz or 10.0)
        period_s, limit_ns = 1.0 / (4.0 * hz), int(1e9 / hz)
        while not self._wd_stop.is_set():
            self.clock.sleep(period_s)
            if self._wd_stop.is_set():
                return
            if self._blocking_call:
                pass  # this driver itself waits on a blocking ur_rtde call and watches it
            elif self._moving() and self.clock.monotonic_ns() - self._heartbeat_ns > limit_ns:
                continue  # the controlling loop stopped watching a motion: let the controller stop it
            c = self._c
            if c is None:
                return
            s = self._poller.latest if self._poller is not None else None
            if s is None or not s.program_running or not s.safety_mode.allows_motion:
                continue  # nothing to feed: a kick would wait on a script that cannot answer
            try:
                with self._cmd_lock:
                    if self._wd_stop.is_set():
                        return
                    # a command sent in the last few controller cycles already counts as an update, and
                    # a kick right behind a real-time command (forceMode, speedL: not acknowledged) could
                    # overwrite it in the command register before the script read it
                    if self.clock.monotonic_ns() - self._last_cmd_ns < int(period_s * 1e9):
                        continue
                    c.kickWatchdog()
                    self._last_cmd_ns = self.clock.monotonic_ns()
            except Exception as e:
                log.warning("UR watchdog kick failed: %s", e)
                return

    def _stop_watchdog_kicks(self) -> None:
        self._wd_stop.set()
        if self._wd_thread is not None and self._wd_thread is not threading.current_thread():
            self._wd_thread.join(timeout=2.0)
            if self._wd_thread.is_alive():
                log.error("UR watchdog thread did not stop")
        self._wd_thread = None

    def _teardown(self) -> None:
        self._stop_watchdog_kicks()
        if self._poller is not None:
            self._poller.stop()
            self._poller.r = None
        _release(self._c, self._r, self._db)
        self._c = self._r = self._db = None
        if self._guard_dir is not None:
            self._guard_dir.cleanup()
            self._guard_dir = None

    def close(self) -> None:
        """Leave force mode, stop motion, end the control script and disconnect (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        self._stop_watchdog_kicks()  # never kick a script that is being stopped (a kick would wait on it)
        if self._c is not None:
            self.stop()
            if self._link_dead is not None:
                # a helper thread may still be inside ur_rtde's control interface: call nothing more on
                # it (the thread's own reference frees it when the call ends)
                self._c = None
            elif self._poller is not None and self._poller.error is None:
                try:
                    self._c.stopScript()
                except Exception:
                    log.exception("stopScript failed")
        self._teardown()

    @property
    def info(self) -> DeviceInfo:
        if self._info is None:
            raise DriverError("URArm not connected")
        return self._info

    # ------------------------------------------------------------------ state
    def _poll(self) -> _StatePoller:
        p = self._poller
        if p is None:
            raise DriverError("URArm not connected")
        if p.error is not None:
            raise p.error
        return p

    def state(self) -> ArmState:
        s = self._poll().latest
        if s is None:
            raise DeviceTimeout("no UR state sample yet")
        return s

    def wait_for_state(self, after_seq: int = -1, timeout_s: float = 1.0) -> ArmState:
        """Block (real time) until a state with ``seq > after_seq`` arrives."""
        return self._poll().wait(after_seq, timeout_s)

    def subscribe(self, maxsize: int = 10_000) -> Subscription[ArmState]:
        return self._poll().fan.subscribe(maxsize)

    def health(self) -> SensorHealth:
        p = self._poll()
        return SensorHealth(samples=p.samples, drops=p.gaps + p.fan.dropped,
                            last_host_ns=None if p.latest is None else p.latest.host_ns)

    @property
    def poller_cpu_s(self) -> float:
        """CPU seconds used by the state poller thread so far (benchmarks)."""
        p = self._poller
        return 0.0 if p is None else p.cpu_s

    @property
    def poller_thread_id(self) -> int | None:
        return None if self._poller is None else self._poller.thread_native_id

    @staticmethod
    def _check_modes(s: ArmState) -> None:
        if not s.safety_mode.allows_motion:
            raise ProtectiveStop(f"UR safety system stopped the arm: safety mode {s.safety_mode.name}",
                                 safety_mode=int(s.safety_mode))
        if s.robot_mode != RobotMode.RUNNING:
            hint = {RobotMode.POWER_OFF: "power it on and release the brakes",
                    RobotMode.IDLE: "release the brakes", RobotMode.POWER_ON: "release the brakes",
                    RobotMode.BACKDRIVE: "leave backdrive mode"}.get(s.robot_mode, "bring it to RUNNING")
            raise ArmNotReady(f"UR robot mode is {s.robot_mode.name}: {hint}")

    def check_ready(self) -> None:
        """Raise ArmNotReady / ProtectiveStop / ConnectionLost unless motion can be commanded now."""
        s = self.state()
        self._check_modes(s)
        if self._db is not None:
            try:
                remote = self._db.isInRemoteControl() if self.polyscope_version[:2] >= (5, 6) else True
            except RuntimeError as e:
                raise ConnectionLost(f"UR dashboard server failed: {e}") from e
            if not remote:
                raise ArmNotReady("UR is in local control: switch the pendant to Remote")
        if self._c is None:
            raise ArmNotReady("URArm has no control interface (not connected)")
        if not s.program_running:
            raise ArmNotReady("ur_rtde's control script is not running on the controller "
                              "(stopped from the pendant or the dashboard?)")

    def unlock_protective_stop(self) -> None:
        """Release a protective stop through the dashboard server (after inspecting its cause).

        The controller refuses within 5 s of the stop (PolyScope rule); that refusal is
        ArmNotReady with the controller's words.
        """
        db = self._db
        if db is None:
            raise DriverError("URArm not connected")
        try:
            db.unlockProtectiveStop()
        except RuntimeError as e:
            raise ArmNotReady(f"UR refused to unlock the protective stop: {e}") from e
        try:
            self.close_popups()
        except DriverError:
            pass

    def close_popups(self) -> None:
        """Close the pendant's popups (the protective-stop dialog among them) via the dashboard."""
        db = self._db
        if db is None:
            raise DriverError("URArm not connected")
        try:
            db.closePopup()
            db.closeSafetyPopup()
        except RuntimeError as e:
            raise ConnectionLost(f"UR dashboard server failed: {e}") from e

    # ------------------------------------------------------------------ commands
    def _control(self) -> Any:
        if self._link_dead is not None:
            raise ConnectionLost(f"RTDE control link to {self.host} given up: {self._link_dead}")
        self._poll()
        c = self._c
        if c is None:
            raise DriverError("URArm not connected")
        if not c.isConnected():
            # never call into ur_rtde's control interface on a dead link: it tries to reconnect inline
            raise ConnectionLost(f"RTDE control connection to {self.host} lost")
        return c

    def _failed(self, what: str) -> DriverError:
        """The typed reason a ur_rtde command returned False."""
        p = self._poller
        if p is not None and p.error is not None:
            return p.error
        try:
            s = self._poll().wait(self.state().seq, 0.1)  # a fresh sample after the failure
        except DriverError as e:
            return e
        err = _not_commandable(s, what)
        if err is not None:
            return err
        if self._c is not None and not self._c.isConnected():
            return ConnectionLost(f"{what} failed: RTDE control connection lost")
        return DriverError(f"{what} failed: the UR controller did not execute it")

    def _space(self) -> None:
        """Wait until two controller cycles have passed since the previous command (call under
        ``_cmd_lock``). ur_rtde does not wait for real-time commands (forceMode, speedL, ...): they
        sit in the script's input registers until it reads them, once a cycle. A command written
        within the same cycle overwrites them unread (seen on the mock: forceMode, then speedL at
        once, and force mode never started)."""
        left = self._last_cmd_ns + int(2e9 * self._cycle_s) - self.clock.monotonic_ns()
        if left > 0:
            self.clock.sleep(left * 1e-9)

    def _run(self, what: str, fn: Any, *args: Any, check: bool = True, bounded: bool = False) -> Any:
        """``c.fn(*args)`` under the command lock. ``bounded``: a stop command, waited for at most
        :data:`STOP_TIMEOUT_S` (:meth:`_call_bounded`)."""
        c = self._control()
        if check:
            self._check_modes(self.state())

        def call() -> Any:
            with self._cmd_lock:
                self._space()
                try:
                    return getattr(c, fn)(*args)
                except RuntimeError as e:
                    raise ConnectionLost(f"{what}: {e}") from e
                finally:
                    self._last_cmd_ns = self.clock.monotonic_ns()  # every command is a watchdog update too

        ok = self._call_bounded(what, call, STOP_TIMEOUT_S) if bounded else call()
        if ok is False:
            raise self._failed(what)
        return ok

    def _call_bounded(self, what: str, call: Any, timeout_s: float) -> Any:
        """``call()`` on a helper thread, waited for at most ``timeout_s``: a stop must not wait for
        ever on a controller that went away in the last moments (ur_rtde then retries its connection
        inside the call for tens of seconds). When it does not return in time, or fails on the link,
        the link is given up (:attr:`_link_dead`: later commands raise ConnectionLost at once, close()
        calls nothing more on it) and ConnectionLost is raised; the arm is left to the RTDE watchdog
        and the controller's own limits."""
        out: list[tuple[bool, Any]] = []
        done = threading.Event()

        def run() -> None:
            try:
                out.append((True, call()))
            except BaseException as e:  # noqa: BLE001 (raised on the caller's thread)
                out.append((False, e))
            finally:
                done.set()

        threading.Thread(target=run, name=f"ur-{what}-{self.host}", daemon=True).start()
        if not done.wait(timeout_s):
            self._link_dead = f"the controller did not take {what} within {timeout_s:g} s"
            log.error("UR: %s; the link is given up (the RTDE watchdog and the controller's own limits stop the arm)",
                      self._link_dead)
            raise ConnectionLost(f"{what}: {self._link_dead}")
        ok, v = out[0]
        if ok:
            return v
        if isinstance(v, ConnectionLost):
            self._link_dead = str(v)
            log.error("UR: %s; the link is given up", v)
        raise v

    def move_linear(self, pose: Vec6, speed_m_s: float, accel_m_s2: float, asynchronous: bool = False) -> None:
        p = _vec("pose", pose)
        v = _positive("speed_m_s", speed_m_s, TOOL_SPEED_MAX_M_S)
        a = _positive("accel_m_s2", accel_m_s2, TOOL_ACCEL_MAX_M_S2)
        self._speed_gen += 1
        self._speeding = False
        before = self._async_status()
        self._run("moveL", "moveL", p, v, a, True)
        if not asynchronous:
            # ur_rtde's blocking moveL cannot be interrupted and hangs on a dead link: run it
            # asynchronously and watch the stream, safety mode and clock instead
            self.wait_async(timeout_s=self.move_timeout_s, started_after=before)

    def speed_linear(self, twist: Vec6, accel_m_s2: float, duration_s: float = 0.0) -> None:
        """Constant TCP velocity until :meth:`stop_linear`; with ``duration_s > 0`` it
        stops by itself after that many clock seconds (speedStop with ``accel_m_s2``)."""
        xd = _vec("twist", twist)
        a = _positive("accel_m_s2", accel_m_s2, TOOL_ACCEL_MAX_M_S2)
        if duration_s < 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        self._speeding = True  # before sending: whatever happens next, a stop must use speedStop
        self._run("speedL", "speedL", xd, a, 0.0)
        self._speed_gen += 1
        if duration_s > 0:
            gen = self._speed_gen

            def _timer() -> None:
                end = self.clock.monotonic_ns() + int(duration_s * 1e9)
                while self._speed_gen == gen and not self._closed:
                    left = (end - self.clock.monotonic_ns()) * 1e-9
                    if left <= 0:
                        break
                    self.heartbeat()  # this timer watches the timed motion
                    self.clock.sleep(min(left, 0.02))
                if self._speed_gen == gen and self._speeding and not self._closed:
                    try:
                        self.stop_linear(a)
                    except DriverError as e:
                        log.warning("speedL timer: stop failed: %s", e)

            threading.Thread(target=_timer, name="ur-speedl-timer", daemon=True).start()

    def stop_linear(self, decel_m_s2: float = 2.0) -> None:
        a = _positive("decel_m_s2", decel_m_s2, TOOL_ACCEL_MAX_M_S2)
        self._speed_gen += 1
        if self._speeding:
            self._run("speedStop", "speedStop", a, check=False, bounded=True)
            self._speeding = False  # only once the stop went through
        else:
            self._run("stopL", "stopL", a, False, check=False, bounded=True)  # returns None in ur_rtde 1.6

    def move_until_contact(self, twist: Vec6, direction: Vec6 | None = None, accel_m_s2: float = 0.5) -> bool:
        """Move at ``twist`` until the controller detects contact; True when it did.

        ``direction`` (default: along ``twist``) is where contact is expected.
        """
        xd = _vec("twist", twist)
        d = [0.0] * 6 if direction is None else _vec("direction", direction)
        a = _positive("accel_m_s2", accel_m_s2, TOOL_ACCEL_MAX_M_S2)
        self._speeding = False
        self._blocking_call = True  # ur_rtde blocks until contact: keep the watchdog fed meanwhile
        try:
            return bool(self._run("moveUntilContact", "moveUntilContact", xd, d, a))
        finally:
            self._blocking_call = False

    def force_mode(self, task_frame: Vec6, selection: Sequence[int], wrench: Vec6,
                   limits: Vec6, mode: int = ForceModeType.FRAME) -> None:
        frame = _vec("task_frame", task_frame)
        sel = [int(s) for s in selection]
        if len(sel) != 6 or any(s not in (0, 1) for s in sel):
            raise ValueError(f"selection must be six 0/1 values, got {list(selection)!r}")
        w = _vec("wrench", wrench)
        lim = _vec("limits", limits)
        if any(x < 0 for x in lim):
            raise ValueError(f"force-mode limits must be >= 0, got {lim}")
        if mode not in (ForceModeType.POINT, ForceModeType.FRAME, ForceModeType.MOTION):
            raise ValueError(f"force mode type must be 1, 2 or 3, got {mode}")
        self._run("forceMode", "forceMode", frame, sel, w, int(mode), lim)
        self._in_force = True

    def force_mode_stop(self) -> None:
        try:
            self._run("forceModeStop", "forceModeStop", check=False, bounded=True)
        finally:
            self._in_force = False

    def zero_ft_sensor(self) -> None:
        self._run("zeroFtSensor", "zeroFtSensor", check=False)

    def set_payload(self, mass_kg: float, cog_m: Vec3 | None = None) -> None:
        m = float(mass_kg)
        if not (0.0 <= m <= 50.0):
            raise ValueError(f"payload mass must be in [0, 50] kg, got {m}")
        cog = [] if cog_m is None else _vec("cog_m", cog_m, 3)
        self._run("setPayload", "setPayload", m, cog, check=False)

    def is_steady(self) -> bool:
        return bool(self._run("isSteady", "isSteady", check=False) is True)

    def async_progress(self) -> int:
        c = self._control()
        try:
            return int(c.getAsyncOperationProgress())
        except RuntimeError as e:
            raise ConnectionLost(f"getAsyncOperationProgress: {e}") from e

    def _async_status(self) -> tuple[int, bool]:
        """(operation id, running) of the control script's async-progress register."""
        c = self._control()
        try:
            st = c.getAsyncOperationProgressEx()
        except RuntimeError as e:
            raise ConnectionLost(f"getAsyncOperationProgressEx: {e}") from e
        return int(st.operationId()), bool(st.isAsyncOperationRunning())

    def wait_async(self, timeout_s: float = 60.0, poll_s: float = 0.004,
                   started_after: tuple[int, bool] | None = None) -> None:
        """Wait (clock seconds) for the running asynchronous move to finish; typed error if it cannot.

        ``started_after``: the :meth:`_async_status` taken before the move was sent; the
        wait then also covers the moment before the script reports the new operation.
        """
        deadline = self.clock.monotonic_ns() + int(timeout_s * 1e9)
        start_deadline = time.monotonic() + 2.0  # real seconds for the script to pick the command up
        while True:
            op, running = self._async_status()
            started = started_after is None or op != started_after[0] or running
            if started and not running:
                # finished -- or ended by the safety system: judge by a sample taken after it
                s = self._poll().wait(self.state().seq, 0.2)
                if not s.safety_mode.allows_motion:
                    raise ProtectiveStop(f"move aborted: UR safety mode {s.safety_mode.name}",
                                         safety_mode=int(s.safety_mode))
                return
            if not started and time.monotonic() > start_deadline:
                raise DriverError("the UR control script did not start the move")
            s = self.state()
            err = _not_commandable(s, "move")
            if err is not None:
                raise err
            if self.clock.monotonic_ns() > deadline:
                raise DeviceTimeout(f"move not finished within {timeout_s} s")
            self.heartbeat()  # this loop watches the move
            time.sleep(poll_s)

    def stop(self) -> None:
        """Leave force mode, then stop motion. Never raises (failures are logged) and never waits
        longer than :data:`STOP_TIMEOUT_S` per command: when the controller went away in the last
        moments (before the state stream's staleness limit could tell), ur_rtde retries its
        connection inside the call for tens of seconds (measured: over 40 s against a killed mock
        controller). Then the link is given up (every later command raises ConnectionLost) and the
        arm is left to what stops it without the client: the RTDE watchdog and the controller's
        own guard (the program halts), or the controller being gone."""
        self._speed_gen += 1
        speeding, self._speeding = self._speeding, False
        self._in_force = False
        c = self._c
        if c is None or self._link_dead is not None:
            return
        try:
            alive = c.isConnected() and (self._poller is None or self._poller.error is None)
        except Exception:
            alive = False
        if not alive:
            log.error("UR stop: the controller link is down; the arm's own safety stops it")
            return
        for what, args in (("forceModeStop", ()), ("speedStop" if speeding else "stopL",
                                                   (2.0,) if speeding else (2.0, False))):
            try:
                self._run(what, what, *args, check=False, bounded=True)
            except ConnectionLost:
                return  # logged; the link is given up
            except Exception as e:
                log.error("UR stop: %s failed: %s", what, e)

    @property
    def in_force_mode(self) -> bool:
        return self._in_force


def _release(*objs: Any) -> None:
    """Disconnect ur_rtde objects and drop them now.

    A ur_rtde destructor disconnects and sleeps ~0.5 s while holding the GIL: left to the
    garbage collector (an object kept in a reference cycle, e.g. by a traceback) it would
    freeze every Python thread at some random later moment, so it must run here, at close.
    """
    for obj in objs:
        if obj is not None:
            try:
                obj.disconnect()
            except Exception:
                log.debug("disconnect failed", exc_info=True)


def _ur_rtde_version() -> str:
    try:
        from importlib.metadata import version

        return version("ur_rtde")
    except Exception:
        return "unknown"


class URForceTorqueSensor(ForceTorqueSensor):
    """The arm's built-in TCP wrench (RTDE ``actual_TCP_force``, base frame) as a sensor.

    ``device_counter`` is the controller time in microseconds. The device bias is
    ``zeroFtSensor``, which needs the control interface: pass the connected ``arm``.
    With ``arm`` given the sensor reuses its state stream (no second RTDE
    connection); otherwise it opens its own receive interface on ``host``.
    """

    device_counter_tick_ns = 1000  # the counter is the controller's clock in microseconds

    def __init__(self, host: str, clock: Clock | None = None, frequency: float = -1.0, *,
                 arm: URArm | None = None, stale_after_s: float = 0.05) -> None:
        super().__init__(clock=clock, stale_after_s=stale_after_s)
        if not host:
            raise ValueError("URForceTorqueSensor needs a host name or IP address")
        self.host = host
        self.frequency = float(frequency)
        self.arm = arm
        self._poller: _StatePoller | None = None
        self._r: Any = None
        self._sub: Subscription[ArmState] | None = None
        self._last_counter: int | None = None
        self._period_us: float = math.inf

    def _open(self) -> DeviceInfo:
        if self.arm is not None:
            self._sub = self.arm.subscribe(maxsize=4096)
            info = self.arm.info
            self.nominal_rate_hz = float(info.extra.get("rtde_frequency_hz", "500"))
            return DeviceInfo(kind="ur-ft", model=info.model, serial=info.serial, firmware=info.firmware,
                              address=f"ur:{self.host}")
        rtde_receive, _, _ = _import_rtde()
        _probe_port(self.host, RTDE_PORT, 2.0)
        try:
            self._r = rtde_receive.RTDEReceiveInterface(self.host, self.frequency, _STATE_VARIABLES)
        except RuntimeError as e:
            raise DeviceNotFound(f"RTDE receive interface to {self.host} failed: {e}") from e
        self.nominal_rate_hz = 500.0 if self.frequency < 0 else self.frequency
        self._poller = _StatePoller(self._r, self.clock, max(0.5, self.stale_after_s), f"ur-ft-{self.host}",
                                    period_s=1.0 / self.nominal_rate_hz)
        self._sub = self._poller.fan.subscribe(maxsize=4096)
        self._poller.start()
        return DeviceInfo(kind="ur-ft", model="UR built-in F/T", address=f"ur:{self.host}",
                          extra={"rtde_frequency_hz": f"{self.nominal_rate_hz:g}"})

    def _close(self) -> None:
        if self._sub is not None:
            self._sub.close()
        if self._poller is not None:
            self._poller.stop()
            self._poller.r = None
        _release(self._r)
        self._poller = self._r = self._sub = None

    def _source_error(self) -> DriverError | None:
        if self._poller is not None:
            return self._poller.error
        if self.arm is not None and self.arm._poller is not None:
            return self.arm._poller.error
        return None

    def _read(self, timeout_s: float) -> Sequence[RawWrench]:
        sub = self._sub
        if sub is None:
            raise ConnectionLost("UR wrench stream not open")
        s = sub.get(timeout=timeout_s)
        if s is None:
            err = self._source_error()
            if err is not None:
                raise ConnectionLost(f"UR wrench stream lost: {err}")
            return ()
        out = []
        for st in (s, *sub.drain()):
            if st.tcp_wrench is None or st.device_time_s is None:
                continue
            counter = int(round(st.device_time_s * 1e6))
            if self._last_counter is not None:
                dt = counter - self._last_counter
                if dt > 0:
                    if dt < 0.75 * self._period_us or self._period_us == math.inf:
                        self._period_us = dt
                    elif dt > 1.5 * self._period_us:
                        self._count(drops=int(round(dt / self._period_us)) - 1)
            self._last_counter = counter
            w = st.tcp_wrench
            out.append(RawWrench((w[0], w[1], w[2]), (w[3], w[4], w[5]), device_counter=counter, host_ns=st.host_ns))
        return out

    def _device_bias(self) -> bool:
        if self.arm is None:
            return False
        self.arm.zero_ft_sensor()
        return True


@dataclass(frozen=True)
class ArmReport:
    """What ``feelit arm`` shows: identity, modes and the TCP pose, read without taking control."""

    host: str
    model: str
    serial: str
    software: str
    remote_control: bool | None  #: None: PolyScope < 5.6 has no remote-control setting
    robot_mode: RobotMode
    safety_mode: SafetyMode
    program_state: str
    tcp_pose: Vec6  #: base frame: x, y, z (m) and rotation vector (rad)
    rtde_rate_hz: float


def inspect_arm(host: str, timeout_s: float = 2.0) -> ArmReport:
    """Read the arm's identity, modes and TCP pose through the dashboard server and the RTDE receive
    interface only: no control script is uploaded, so a program on the pendant keeps running and
    nothing moves."""
    rtde_receive, _rtde_control, dashboard_client = _import_rtde()
    _probe_port(host, DASHBOARD_PORT, timeout_s)
    _probe_port(host, RTDE_PORT, timeout_s)
    db = dashboard_client.DashboardClient(host)
    try:
        db.connect()
        version = db.polyscopeVersion().strip()
        m = [int(x) for x in version.replace("URSoftware", "").strip().split(".")[:2] if x.isdigit()]
        new = tuple(m) >= (5, 6)
        serial = db.getSerialNumber().strip() if new else ""
        model = db.getRobotModel().strip()
        remote = bool(db.isInRemoteControl()) if new else None
        program = db.programState().strip()
    except RuntimeError as e:
        raise ConnectionLost(f"the UR dashboard server at {host}:{DASHBOARD_PORT} did not answer ({e})") from e
    finally:
        try:
            db.disconnect()
        except RuntimeError:
            pass
    try:
        r = rtde_receive.RTDEReceiveInterface(host, -1.0, ["timestamp", "actual_TCP_pose", "robot_mode",
                                                          "safety_mode"])
    except RuntimeError as e:
        raise DeviceNotFound(f"RTDE receive interface to {host} failed: {e}") from e
    try:
        t0 = r.getTimestamp()
        deadline = time.monotonic() + timeout_s
        while r.getTimestamp() == t0 and time.monotonic() < deadline:
            time.sleep(0.002)
        pose = tuple(float(v) for v in r.getActualTCPPose())
        rm, sm = RobotMode(int(r.getRobotMode())), SafetyMode(int(r.getSafetyMode()))
        rate = 500.0 if version.replace("URSoftware", "").strip()[:1] >= "5" else 125.0
    finally:
        _release(r)
    return ArmReport(host, model, serial, version, remote, rm, sm, program, pose, rate)  # type: ignore[arg-type]
