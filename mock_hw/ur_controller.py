"""A mock Universal Robots controller at the protocol level.

ur_rtde's own ``RTDEReceiveInterface`` / ``RTDEControlInterface`` (and
``DashboardClient``) connect to it unchanged.  It serves, on one loopback address
(any ``127.x.y.z``, so tests can run several controllers at once):

* **RTDE** (port 30004, protocol v2): :mod:`mock_hw.rtde_protocol`.  Every client
  gets its own output recipe at the frequency it asked for (500 Hz divides down to
  250, 125, ...); input recipes are numbered 1, 2, ... per connection, apart from
  the output recipe ids, and write the shared input registers.
* **Dashboard server** (port 29999): the banner ``Connected: Universal Robots
  Dashboard Server`` and the text commands ur_rtde and an operator use
  (``PolyscopeVersion``, ``get serial number``, ``is in remote control``,
  ``robotmode``, ``safetymode``, ``safetystatus``, ``running``, ``programState``,
  ``power on``/``off``, ``brake release``, ``unlock protective stop``,
  ``close popup``, ``close safety popup``, ``popup``, ``stop``, ``play``, ``pause``,
  ``get robot model``, ``quit``...), answered with the replies of the Dashboard
  Server manual (UR support article "Dashboard server e-Series, port 29999").
  Anything else gets ``could not understand: '<cmd>'`` as PolyScope does.
* **Script port** (30003): accepts ur_rtde's control-script upload; the script's
  register protocol is emulated by :class:`mock_hw.ur_script.ControlScript`.

The controller owns a thread that steps the simulated world at 500 Hz *real time*
(the RTDE period ur_rtde expects): each tick advances the world to the given
clock's time, so with a ``ScaledClock(factor)`` every packet advances the world by
``2 ms * factor``.  RTDE ``timestamp`` is world time (s).

Fault injection: :meth:`MockURController.disconnect` (drop every connection,
optionally refuse new ones for a while), :meth:`protective_stop`,
:meth:`set_remote_control`, :meth:`power_off`, :meth:`freeze_stream` (a controller
that stops streaming without closing sockets), and on the RTDE data output a
:class:`mock_hw.faults.Faults` (``faults=`` or :attr:`MockURController.faults`), one
request per output package (control tick with at least one package due):

* ``drop(n)``: the next *n* data packages are skipped for every client, as a
  controller short of time does ("it will skip some output packages and only send the
  most recent data", RTDE guide); the timestamp jumps by the skipped steps;
* ``drop_bytes(n)``: the next package is sent without its last *n* bytes (its size
  field unchanged, so the client's framing slips);
* ``corrupt(n)``: the next *n* packages carry a wrong size field (header says 3
  bytes, a header alone; the body follows as if it were the next packet);
* ``garbage(n)``: *n* random bytes are written before the next package;
* ``silence(s)``: no data package for *s* seconds (clock time), sockets kept open;
* ``disconnect()``: as :meth:`MockURController.disconnect`.

Which connections get drop_bytes / corrupt / garbage: every streaming RTDE client, or,
with ``fault_variable`` set (e.g. ``"actual_TCP_pose"``), only those whose output recipe
has that variable (ur_rtde's receive interface and not its control interface).

The control script's RTDE watchdog (``setWatchdog``) is enforced by
:mod:`mock_hw.ur_script`: it stops the script when the input register goes stale.

What it does not do: run URScript (other uploads are logged and ignored), the
primary/secondary client interfaces (30001/30002), joint-space commands, servoing,
real kinematics (joint positions come from the world).
"""
from __future__ import annotations

import gc
import logging
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from drivers.clock import Clock, MonotonicClock
from drivers.types import RobotMode, SafetyMode

from . import rtde_protocol as rp
from .faults import Faults
from .forked import ForkedChild
from .ur_script import (ControlScript, Registers, WorldLike, find_force_guard, looks_like_control_script,
                        register_offset)

__all__ = ["MockURController", "URControllerCore", "RTDE_PORT", "DASHBOARD_PORT", "SCRIPT_PORT",
           "DASHBOARD_BANNER"]

log = logging.getLogger(__name__)

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
DASHBOARD_BANNER = "Connected: Universal Robots Dashboard Server"
CONTROL_HZ = 500.0
_MIN_GAP_NS = 700_000

# runtime_state values (RTDE guide, "runtime_state")
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2

# robot_status_bits / safety_status_bits (RTDE guide, "robot_status_bits", "safety_status_bits")
_ROBOT_POWER_ON = 1 << 0
_ROBOT_PROGRAM_RUNNING = 1 << 1
_SAFETY_BITS = {
    SafetyMode.NORMAL: 1 << 0,
    SafetyMode.REDUCED: 1 << 1,
    SafetyMode.PROTECTIVE_STOP: 1 << 2,
    SafetyMode.RECOVERY: 1 << 3,
    SafetyMode.SAFEGUARD_STOP: 1 << 4,
    SafetyMode.SYSTEM_EMERGENCY_STOP: (1 << 5) | (1 << 7),
    SafetyMode.ROBOT_EMERGENCY_STOP: (1 << 6) | (1 << 7),
    SafetyMode.VIOLATION: 1 << 8,
    SafetyMode.FAULT: 1 << 9,
}
_STOPPED_DUE_TO_SAFETY = 1 << 10


def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise OSError(f"mock UR controller: cannot listen on {host}:{port}: {e.strerror}") from e
    s.listen(8)
    s.settimeout(0.1)
    return s


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return buf


@dataclass
class _RtdeClient:
    sock: socket.socket
    addr: Any
    lock: threading.Lock
    output: rp.Recipe | None = None
    divider: int = 1
    started: bool = False
    inputs: dict[int, rp.Recipe] | None = None
    protocol: int = 1
    sent: int = 0
    frequency_hz: float | None = None  #: output frequency the client asked for in its setup


class URControllerCore:
    """The controller itself, in this process (threads): RTDE 30004, dashboard 29999, script 30003 on ``host``.

    ``world`` is the simulated arm (a ``ContactWorld``; default: a new one);
    ``clock`` the time source the world follows (default real time). ``version`` is
    the PolyScope/controller version reported (5.x = e-Series, 500 Hz; 3.x = CB3).
    ``faults``: fault injection on the RTDE data output (module docstring);
    ``fault_variable``: apply drop_bytes/corrupt/garbage only to clients streaming it.
    Use as a context manager, or :meth:`start` / :meth:`close`.
    """

    def __init__(self, host: str = "127.0.0.1", world: WorldLike | None = None, clock: Clock | None = None, *,
                 version: tuple[int, int, int, int] = (5, 11, 1, 108318), serial: str = "20235500042",
                 model: str = "UR5", remote_control: bool = True, powered: bool = True,
                 rtde_port: int = RTDE_PORT, dashboard_port: int = DASHBOARD_PORT,
                 script_port: int = SCRIPT_PORT, faults: Faults | None = None,
                 fault_variable: str | None = None) -> None:
        if not host.startswith("127."):
            raise ValueError(f"the mock UR controller serves loopback addresses only (127.x.y.z), got {host!r}")
        if fault_variable is not None and rp.variable_type(fault_variable) == "NOT_FOUND":
            raise ValueError(f"fault_variable {fault_variable!r} is not an RTDE output")
        if world is None:
            from .world import ContactWorld  # the probe engineer's simulated contact world

            world = ContactWorld()
        self.host = host
        self.world = world
        self.clock: Clock = clock or MonotonicClock()
        self.version = version
        self.serial = serial
        self.model = model
        self.ports = {"rtde": rtde_port, "dashboard": dashboard_port, "script": script_port}
        self.remote_control = remote_control
        self.powered = powered
        self.brakes_released = powered
        self.regs = Registers()
        self.script: ControlScript | None = None
        self.script_uploads = 0
        self.script_end_reason: str | None = None  #: why the last control script ended (None: none ended)
        self.ticks = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listeners: dict[str, socket.socket] = {}
        self._rtde_clients: list[_RtdeClient] = []
        self._other_socks: list[socket.socket] = []
        self._refuse_until = 0.0
        self._frozen = False
        self._world_t0 = 0
        self._clock_t0 = 0
        self._steps = 0
        self._last_tick_ns = 0
        self.max_tick_gap_ns = 0  #: longest real time between two control ticks (host load)
        self.skipped_steps = 0  #: control steps the world advanced without a packet (host overload)
        self._step_ns = int(1e9 / CONTROL_HZ)
        self.output_recipes: list[tuple[str, ...]] = []
        self.dashboard_log: list[str] = []  #: every dashboard command received (tests)
        self._prev_q: tuple[float, ...] | None = None
        self._values: dict[str, Any] = self._default_values()
        self.send_times_ns: list[tuple[float, int]] | None = None  #: (timestamp, send monotonic ns) when recording
        self.faults = faults or Faults()
        self.fault_variable = fault_variable
        self.output_frequencies: list[float] = []  #: Hz each output setup asked for (protocol v2), in order
        self.packages_sent = 0  #: data packages sent, all clients so far (packets_sent: current clients)
        self.packages_dropped = 0  #: output ticks skipped by an injected drop
        self.packages_damaged = 0  #: packages sent cut short, with a wrong size or after garbage (per client)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "URControllerCore":
        for name, port in self.ports.items():
            self._listeners[name] = _listen(self.host, port)
        self._world_t0 = int(self.world.time_ns)
        self._clock_t0 = self.clock.monotonic_ns()
        #: world time per control tick: 2 ms, times the ScaledClock factor when the clock has one
        self._step_ns = int(round(1e9 / CONTROL_HZ * float(getattr(self.clock, "factor", 1.0))))
        self._update_state()
        for name, fn in (("rtde", self._serve_rtde), ("dashboard", self._serve_dashboard),
                         ("script", self._serve_script)):
            self._spawn(f"mock-ur-{name}-accept", self._accept_loop, name, fn)
        self._spawn("mock-ur-control", self._control_loop)
        log.info("mock UR controller on %s (RTDE %d, dashboard %d, script %d)", self.host,
                 self.ports["rtde"], self.ports["dashboard"], self.ports["script"])
        return self

    def close(self) -> None:
        self._stop.set()
        for s in self._listeners.values():
            s.close()
        self._drop_connections()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads.clear()

    def __enter__(self) -> "URControllerCore":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _spawn(self, name: str, fn: Callable[..., None], *args: Any) -> None:
        t = threading.Thread(target=fn, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # ------------------------------------------------------------------ fault injection
    def disconnect(self, refuse_s: float = 0.0) -> None:
        """Close every client connection; refuse new ones for ``refuse_s`` (real) seconds."""
        self._refuse_until = time.monotonic() + refuse_s
        self._drop_connections()
        log.warning("mock UR controller: all connections dropped (refusing for %.1f s)", refuse_s)

    def protective_stop(self, reason: str = "injected protective stop") -> None:
        """Put the arm into protective stop (as the world does on excessive force)."""
        with self._lock:
            self.world.trigger_protective_stop(reason)

    def set_remote_control(self, enabled: bool) -> None:
        """The pendant's local/remote switch (dashboard ``is in remote control``)."""
        self.remote_control = enabled

    def power_off(self) -> None:
        """Robot powered off (robot mode POWER_OFF): motions refused until ``power on`` + ``brake release``."""
        with self._lock:
            self.powered = False
            self.brakes_released = False
            self.world.stop_linear(10.0)

    def freeze_stream(self, frozen: bool = True) -> None:
        """Stop (or resume) sending RTDE data without closing the sockets."""
        self._frozen = frozen

    def silence(self, seconds: float | None) -> None:
        """No RTDE data package for ``seconds`` of the controller's clock (forever if None; 0 ends it)."""
        self.faults.silence(seconds, self.clock.monotonic_ns())

    def stats(self) -> dict[str, Any]:
        """Counters for tests and benchmarks."""
        s = self.script
        return {"ticks": self.ticks, "script_uploads": self.script_uploads, "program_running": self.program_running,
                "commands_done": 0 if s is None else s.commands_done, "rtde_clients": len(self._rtde_clients),
                "packets_sent": sum(c.sent for c in self._rtde_clients), "robot_mode": self.robot_mode(),
                "safety_mode": self.safety_mode(), "remote_control": self.remote_control,
                "output_recipes": list(self.output_recipes),
                "input_recipes": [len(c.inputs or {}) for c in self._rtde_clients], "skipped_steps": self.skipped_steps,
                "max_tick_gap_ms": self.max_tick_gap_ns * 1e-6, "world_time_ns": int(self.world.time_ns),
                "dashboard_commands": sorted(set(self.dashboard_log)),
                "output_frequencies_hz": list(self.output_frequencies),
                "guard_ceiling_n": None if s is None or s.guard is None else s.guard.ceiling_n,
                "guard_peak_n": 0.0 if s is None else s.guard_peak_n,
                "script_end_reason": self.script_end_reason,
                "client_frequencies_hz": [c.frequency_hz for c in self._rtde_clients if c.output is not None],
                "packages_sent": self.packages_sent, "packages_dropped": self.packages_dropped,
                "packages_damaged": self.packages_damaged,
                "faults_injected": dict(self.faults.injected)}

    def record_send_times(self, enabled: bool = True) -> list[tuple[float, int]]:
        """Start (or stop) recording ``(timestamp, send time ns)`` of every RTDE packet; returns the record so far."""
        rec = self.send_times_ns or []
        self.send_times_ns = [] if enabled else None
        return rec

    # ------------------------------------------------------------------ state
    def robot_mode(self) -> int:
        if not self.powered:
            return int(RobotMode.POWER_OFF)
        if not self.brakes_released:
            return int(RobotMode.IDLE)
        return int(self.world.robot_mode())

    def safety_mode(self) -> int:
        return int(self.world.safety_mode())

    def motion_allowed(self) -> bool:
        return (self.robot_mode() == RobotMode.RUNNING
                and SafetyMode(self.safety_mode()).allows_motion)

    @property
    def program_running(self) -> bool:
        s = self.script
        return s is not None and s.running

    def _default_values(self) -> dict[str, Any]:
        vals: dict[str, Any] = {}
        for name, typ in rp._OUTPUTS.items():
            k = rp.TYPE_FORMATS[typ][1]
            zero: Any = False if typ == "BOOL" else (0.0 if typ in ("DOUBLE", "VECTOR3D", "VECTOR6D") else 0)
            vals[name] = zero if k == 1 else (zero,) * k
        vals["speed_scaling"] = 1.0
        vals["target_speed_fraction"] = 1.0
        vals["actual_main_voltage"] = 48.0
        vals["actual_robot_voltage"] = 48.0
        vals["joint_temperatures"] = (30.0,) * 6
        vals["joint_mode"] = (253,) * 6  # JOINT_RUNNING_MODE
        vals["payload"] = 0.0
        vals["tool_temperature"] = 30.0
        return vals

    def _update_state(self) -> None:
        """Refresh the output variables from the world (called with the lock held)."""
        w = self.world
        v = self._values
        t = int(w.time_ns) * 1e-9
        q = tuple(float(x) for x in w.joint_positions())
        dt = 1.0 / CONTROL_HZ
        qd = (0.0,) * 6 if self._prev_q is None else tuple((a - b) / dt for a, b in zip(q, self._prev_q))
        self._prev_q = q
        pose = tuple(float(x) for x in w.tcp_pose())
        speed = tuple(float(x) for x in w.tcp_speed())
        rmode = self.robot_mode()
        smode = self.safety_mode()
        v["timestamp"] = t
        v["actual_execution_time"] = 0.3
        v["actual_q"] = v["target_q"] = q
        v["actual_qd"] = v["target_qd"] = qd
        v["actual_TCP_pose"] = v["target_TCP_pose"] = pose
        v["actual_TCP_speed"] = v["target_TCP_speed"] = speed
        v["actual_TCP_force"] = tuple(float(x) for x in w.ur_tcp_wrench())
        v["tcp_force_scalar"] = sum(x * x for x in v["actual_TCP_force"][:3]) ** 0.5
        v["robot_mode"] = rmode
        v["safety_mode"] = v["safety_status"] = smode
        running = self.program_running
        v["runtime_state"] = RUNTIME_PLAYING if running else RUNTIME_STOPPED
        v["robot_status_bits"] = (_ROBOT_POWER_ON if self.powered else 0) | (_ROBOT_PROGRAM_RUNNING if running else 0)
        sbits = _SAFETY_BITS.get(SafetyMode(smode), 0) if smode in SafetyMode._value2member_map_ else 0
        if not SafetyMode(smode).allows_motion:
            sbits |= _STOPPED_DUE_TO_SAFETY
        v["safety_status_bits"] = sbits
        regs = self.regs
        for i in range(48):
            v[f"output_int_register_{i}"] = regs.out_int[i]
            v[f"output_double_register_{i}"] = regs.out_double[i]
            v[f"input_int_register_{i}"] = regs.in_int[i]
            v[f"input_double_register_{i}"] = regs.in_double[i]

    # ------------------------------------------------------------------ control loop
    def _control_loop(self) -> None:
        period_ns = int(1e9 / CONTROL_HZ)
        next_ns = time.monotonic_ns()
        while not self._stop.is_set():
            next_ns += period_ns
            delay = next_ns - time.monotonic_ns()
            if delay < -20 * period_ns:  # fell far behind (debugger, overload): rebase, do not burst
                next_ns = time.monotonic_ns()
                delay = 0
            # a real controller never bunches packets; catching up after a late tick keeps at
            # least _MIN_GAP_NS between packets so a latest-sample client can still see each one
            time.sleep(max(delay, _MIN_GAP_NS) * 1e-9)
            now = time.monotonic_ns()
            if self._last_tick_ns:
                self.max_tick_gap_ns = max(self.max_tick_gap_ns, now - self._last_tick_ns)
            self._last_tick_ns = now
            try:
                with self._lock:
                    # world time follows the clock on the grid of control steps (2 ms times the
                    # clock's speed-up), so RTDE timestamps are exact multiples of the step; an
                    # overloaded host skips whole steps (visible as timestamp gaps) rather than
                    # letting the world fall behind the clock
                    steps = (self.clock.monotonic_ns() - self._clock_t0) // self._step_ns
                    k = max(steps, self._steps + 1)
                    self.skipped_steps += k - self._steps - 1
                    self._steps = k
                    self.world.advance_to(self._world_t0 + k * self._step_ns)
                    if self.script is not None:
                        self.script.step()
                    self._update_state()
                    self.ticks += 1
                if not self._frozen:
                    self._broadcast()
            except Exception:
                log.exception("mock UR controller: control cycle failed")

    def _broadcast(self) -> None:
        f = self.faults
        if f.disconnect_requested.is_set():
            f.disconnect_requested.clear()
            self.disconnect()
            return
        due = [c for c in list(self._rtde_clients)
               if c.started and c.output is not None and not self._steps % c.divider]
        if not due or f.is_silent(self.clock.monotonic_ns()):
            return
        if f.take_drop():  # the controller skipped this output package, for every client
            self.packages_dropped += 1
            return
        n_garbage, n_cut, corrupt = f.take_garbage(), f.take_drop_bytes(), f.take_corrupt()
        junk = f.random_bytes(n_garbage) if n_garbage else b""
        for c in due:
            try:
                pkt = c.output.encode(self._values)  # type: ignore[union-attr]
            except KeyError as e:
                log.error("mock UR controller: no value for output %s", e)
                continue
            if (junk or n_cut or corrupt) and self._fault_applies(c):
                if corrupt:  # a size field of 3 (a bare header): the body is read as the next packet
                    pkt = rp.HEADER.pack(rp.HEADER.size, rp.RTDE_DATA_PACKAGE) + pkt[rp.HEADER.size:]
                if n_cut:
                    pkt = pkt[:max(0, len(pkt) - n_cut)]
                pkt = junk + pkt
                self.packages_damaged += 1
            try:
                with c.lock:
                    c.sock.sendall(pkt)
                c.sent += 1
                self.packages_sent += 1
                rec = self.send_times_ns
                if rec is not None:
                    rec.append((self._values["timestamp"], time.monotonic_ns()))
            except OSError:
                self._forget(c)

    def _fault_applies(self, c: _RtdeClient) -> bool:
        return self.fault_variable is None or (c.output is not None and self.fault_variable in c.output.names)

    # ------------------------------------------------------------------ connections
    def _accept_loop(self, name: str, serve: Callable[[socket.socket, Any], None]) -> None:
        lsock = self._listeners[name]
        while not self._stop.is_set():
            try:
                conn, addr = lsock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            if time.monotonic() < self._refuse_until:
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(None)
            self._spawn(f"mock-ur-{name}-{addr[1]}", serve, conn, addr)

    def _drop_connections(self) -> None:
        for c in list(self._rtde_clients):
            self._forget(c)
        for s in list(self._other_socks):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self._other_socks.clear()

    def _forget(self, c: _RtdeClient) -> None:
        if c in self._rtde_clients:
            self._rtde_clients.remove(c)
        try:
            c.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        c.sock.close()

    # ------------------------------------------------------------------ RTDE
    def _serve_rtde(self, sock: socket.socket, addr: Any) -> None:
        c = _RtdeClient(sock, addr, threading.Lock(), inputs={})
        self._rtde_clients.append(c)
        try:
            while not self._stop.is_set():
                size, ptype = rp.HEADER.unpack(_recv_exact(sock, rp.HEADER.size))
                payload = _recv_exact(sock, size - rp.HEADER.size) if size > rp.HEADER.size else b""
                reply = self._rtde_packet(c, ptype, payload)
                if reply is not None:
                    with c.lock:
                        sock.sendall(reply)
        except (ConnectionError, OSError, struct.error):
            pass
        finally:
            self._forget(c)

    def _rtde_packet(self, c: _RtdeClient, ptype: int, payload: bytes) -> bytes | None:
        if ptype == rp.RTDE_REQUEST_PROTOCOL_VERSION:
            (ver,) = struct.unpack(">H", payload[:2])
            ok = ver in (1, 2)
            if ok:
                c.protocol = ver
            return rp.pack(ptype, bytes([1 if ok else 0]))
        if ptype == rp.RTDE_GET_URCONTROL_VERSION:
            return rp.pack(ptype, struct.pack(">IIII", *self.version))
        if ptype == rp.RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS:
            if c.protocol >= 2:
                (freq,) = struct.unpack(">d", payload[:8])
                names = rp.parse_names(payload[8:])
                c.frequency_hz = freq
                self.output_frequencies.append(freq)
            else:
                freq, names = CONTROL_HZ, rp.parse_names(payload)
            recipe = rp.Recipe.build(1, names, inputs=False)
            if not recipe.valid:
                bad = [n for n, t in zip(recipe.names, recipe.types) if t == "NOT_FOUND"]
                log.warning("mock UR controller: RTDE outputs not found: %s", ", ".join(bad))
            else:
                c.output = recipe
                self.output_recipes.append(recipe.names)
                freq = min(max(freq, 1.0), CONTROL_HZ)
                c.divider = max(1, round(CONTROL_HZ / freq))
            return rp.pack(ptype, recipe.type_reply() if c.protocol >= 2 else recipe.type_reply()[1:])
        if ptype == rp.RTDE_CONTROL_PACKAGE_SETUP_INPUTS:
            assert c.inputs is not None
            rid = len(c.inputs) + 1
            recipe = rp.Recipe.build(rid, rp.parse_names(payload), inputs=True)
            if recipe.valid:
                c.inputs[rid] = recipe
            else:
                recipe = rp.Recipe(0, recipe.names, recipe.types, recipe.struct)
            return rp.pack(ptype, recipe.type_reply())
        if ptype == rp.RTDE_CONTROL_PACKAGE_START:
            c.started = c.output is not None or bool(c.inputs)
            return rp.pack(ptype, bytes([1 if c.started else 0]))
        if ptype == rp.RTDE_CONTROL_PACKAGE_PAUSE:
            c.started = False
            return rp.pack(ptype, b"\x01")
        if ptype == rp.RTDE_DATA_PACKAGE:
            assert c.inputs is not None
            recipe = c.inputs.get(payload[0]) if payload else None
            if recipe is None:
                log.warning("mock UR controller: data package for unknown input recipe %s", payload[:1])
                return None
            vals = recipe.decode(payload)
            with self._lock:
                for name, val in vals.items():
                    self._write_input(name, val)
            return None
        if ptype == rp.RTDE_TEXT_MESSAGE:
            log.info("mock UR controller: RTDE text message from client: %r", payload)
            return None
        log.warning("mock UR controller: RTDE packet type %r not supported by the mock", chr(ptype))
        return None

    def _write_input(self, name: str, val: Any) -> None:
        if name.startswith("input_int_register_"):
            i = int(name.rsplit("_", 1)[1])
            self.regs.in_int[i] = int(val)
            self.regs.in_int_written_ns[i] = self.world.time_ns
        elif name.startswith("input_double_register_"):
            self.regs.in_double[int(name.rsplit("_", 1)[1])] = float(val)
        # other inputs (digital outputs, speed slider, external wrench) are accepted and ignored

    # ------------------------------------------------------------------ script port
    def _serve_script(self, sock: socket.socket, addr: Any) -> None:
        self._other_socks.append(sock)
        buf = b""
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([sock], [], [], 0.05)
                if r:
                    chunk = sock.recv(65536)
                    if not chunk:
                        break
                    buf += chunk
                    continue
                if buf:  # a pause after data: one upload is complete
                    self._script_uploaded(buf.decode("utf-8", errors="replace"))
                    buf = b""
        except OSError:
            pass
        finally:
            if buf:
                self._script_uploaded(buf.decode("utf-8", errors="replace"))
            sock.close()

    def _script_uploaded(self, text: str) -> None:
        self.script_uploads += 1
        if not looks_like_control_script(text):
            first = text.strip().splitlines()[0] if text.strip() else ""
            log.warning("mock UR controller: script upload (%d bytes, %r...) not supported by the mock: "
                        "only ur_rtde's control script is executed", len(text), first[:60])
            return
        with self._lock:
            if self.script is not None and self.script.running:
                self.script.stop("replaced by a new upload")
            self.regs.out_int[:] = [0] * 48
            guard = find_force_guard(text)
            self.script = ControlScript(self.world, self.regs, offset=register_offset(text),
                                        motion_allowed=self.motion_allowed, on_exit=self._script_exited,
                                        guard=guard)
        log.info("mock UR controller: ur_rtde control script started (register offset %d, %s)",
                 self.script.off, f"force guard {guard.ceiling_n:.1f} N" if guard else "no force guard")

    def _script_exited(self, reason: str) -> None:
        self.script_end_reason = reason
        # a program that ends leaves no force mode and no motion behind
        try:
            self.world.force_mode_stop()
            self.world.stop_linear(10.0)
        except Exception:
            log.exception("mock UR controller: stopping the world after script exit failed")
        log.info("mock UR controller: control script ended (%s)", reason)

    # ------------------------------------------------------------------ dashboard
    def _serve_dashboard(self, sock: socket.socket, addr: Any) -> None:
        self._other_socks.append(sock)
        f = sock.makefile("rb")
        try:
            sock.sendall((DASHBOARD_BANNER + "\n").encode())
            for raw in f:
                cmd = raw.decode("utf-8", errors="replace").strip()
                if not cmd:
                    continue
                reply, close = self._dashboard(cmd)
                sock.sendall((reply + "\n").encode())
                if close:
                    break
        except OSError:
            pass
        finally:
            f.close()
            sock.close()

    def dashboard_reply(self, cmd: str) -> str:
        return self._dashboard(cmd)[0]

    def _dashboard(self, cmd: str) -> tuple[str, bool]:
        """Reply to one dashboard command (Dashboard Server e-Series manual)."""
        low = cmd.lower()
        self.dashboard_log.append(cmd)
        maj, minor, bugfix, build = self.version
        with self._lock:
            if low == "polyscopeversion":
                return f"URSoftware {maj}.{minor}.{bugfix}.{build} (Mar 22 2021)", False
            if low == "version":
                return f"{maj}.{minor}.{bugfix}.{build}", False
            if low == "get serial number":
                return self.serial, False
            if low == "get robot model":
                return self.model, False
            if low == "is in remote control":
                return "true" if self.remote_control else "false", False
            if low == "robotmode":
                return f"Robotmode: {RobotMode(self.robot_mode()).name}", False
            if low == "safetymode":
                return f"Safetymode: {SafetyMode(self.safety_mode()).name}", False
            if low == "safetystatus":
                return f"Safetystatus: {SafetyMode(self.safety_mode()).name}", False
            if low == "running":
                return f"Program running: {'true' if self.program_running else 'false'}", False
            if low == "programstate":
                return ("PLAYING rtde_control" if self.program_running else "STOPPED <unnamed>"), False
            if low == "get loaded program":
                return "No program loaded", False
            if low == "quit":
                return "Disconnected", True
            if not self.remote_control and low in ("power on", "power off", "brake release", "play", "stop",
                                                   "pause", "unlock protective stop", "shutdown"):
                return "Command is not allowed due to safety reasons.", False
            if low == "power on":
                self.powered = True
                return "Powering on", False
            if low == "power off":
                self.power_off()
                return "Powering off", False
            if low == "brake release":
                if not self.powered:
                    return "Brake release failed: robot is powered off", False
                self.brakes_released = True
                return "Brake releasing", False
            if low == "unlock protective stop":
                if SafetyMode(self.safety_mode()) != SafetyMode.PROTECTIVE_STOP:
                    return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of " \
                           "protective stop before unlocking", False
                self.world.clear_protective_stop()
                return "Protective stop releasing", False
            if low in ("close popup", "close safety popup"):
                return ("closing popup" if low == "close popup" else "closing safety popup"), False
            if low.startswith("popup "):
                return "showing popup", False
            if low.startswith("addtolog "):
                return "Added log message", False
            if low == "stop":
                # "Stopped" also when nothing runs: ur_rtde's takeover of a running control script
                # sends stopScript, then dashboard stop, and throws on any other answer
                if self.script is not None and self.script.running:
                    self.script.stop("dashboard stop")
                return "Stopped", False
            if low == "pause":
                return "Failed to execute: pause", False
            if low == "play":
                return "Failed to execute: play", False
            if low == "restart safety":
                return "Restarting safety", False
        log.warning("mock UR controller: dashboard command %r not supported by the mock", cmd)
        return f"could not understand: '{cmd}'", False


class _ChildProxy:
    """An object of the child process (the world, the faults), seen from the parent: attribute
    reads and method calls over the pipe (values are copied: read them again to see changes)."""

    def __init__(self, ctl: "MockURController", target: str) -> None:
        object.__setattr__(self, "_ctl", ctl)
        object.__setattr__(self, "_target", target)

    def __getattr__(self, name: str) -> Any:
        kind, value = self._ctl._request("getattr", self._target, name)
        if kind == "callable":
            return lambda *a, **k: self._ctl._request("call", self._target, name, a, k)
        return value


def _child_main(conn: Any, kwargs: dict[str, Any]) -> None:
    """Body of the isolated controller process: run the core, answer the parent's requests."""
    # The fork copied the parent's heap, garbage included. Never collect it here: a collected
    # ur_rtde object runs its destructor, which sleeps 0.5 s holding this process's GIL and
    # would stall the 500 Hz control loop.
    gc.freeze()
    try:
        core = URControllerCore(**kwargs).start()
    except BaseException as e:  # report why we could not start (address in use, bad host)
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ok", None))
    try:
        while True:
            try:
                req = conn.recv()
            except (EOFError, OSError):
                break  # the parent is gone
            op = req[0]
            if op == "close":
                break
            try:
                if op == "core":
                    _, name, args, kw = req
                    result: Any = getattr(core, name)(*args, **kw)
                elif op == "getattr":
                    attr = getattr(getattr(core, req[1]), req[2])
                    result = ("callable", None) if callable(attr) else ("value", attr)
                elif op == "call":
                    _, target, name, args, kw = req
                    with core._lock:
                        result = getattr(getattr(core, target), name)(*args, **kw)
                else:
                    raise ValueError(f"unknown request {op!r}")
                conn.send(("ok", result))
            except Exception as e:
                conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        core.close()
        try:
            conn.send(("closed", None))
        except OSError:
            pass


class MockURController:
    """A mock UR controller on ``host`` (any 127.x.y.z), for tests and the demo.

    ``isolate=True`` (default) runs the controller in a forked child process: the
    ur_rtde Python constructors hold the GIL while they connect and handshake, so a
    controller served by threads of the *same* process would deadlock them.  The
    child starts from a copy of ``world`` and ``clock`` (fork: same ScaledClock
    origin, so both processes share one simulated timeline) and owns the live world
    from then on; :attr:`world` forwards attribute reads and method calls to it
    (``ctl.world.tcp_pose()``, ``ctl.world.ft_wrench`` as a mock-sensor source).
    ``isolate=False`` serves from threads of this process (for clients that do not
    hold the GIL, e.g. a raw-socket test, or inside a dedicated hardware process).

    Fault injection: :meth:`disconnect`, :meth:`protective_stop`,
    :meth:`set_remote_control`, :meth:`power_off`, :meth:`freeze_stream`, :meth:`silence`,
    and :attr:`faults` (RTDE output packages: drop, drop_bytes, corrupt, garbage; once
    started, the child's :class:`~mock_hw.faults.Faults` seen through a proxy).
    """

    def __init__(self, host: str = "127.0.0.1", world: WorldLike | None = None, clock: Clock | None = None, *,
                 isolate: bool = True, **kw: Any) -> None:
        if not host.startswith("127."):
            raise ValueError(f"the mock UR controller serves loopback addresses only (127.x.y.z), got {host!r}")
        self.host = host
        self.isolate = isolate
        self._kwargs = dict(host=host, world=world, clock=clock, **kw)
        self._core: URControllerCore | None = None
        self._child = ForkedChild(_child_main, (self._kwargs,), f"mock UR controller on {host}")
        self.world: Any = world
        #: the RTDE output's fault injection (``ctl.faults.drop(5)``; ``ctl.faults.injected`` is a copy)
        self.faults: Any = None

    def start(self) -> "MockURController":
        if not self.isolate:
            self._core = URControllerCore(**self._kwargs).start()
            self.world = self._core.world
            self.faults = self._core.faults
            return self
        self._child.start(20.0)
        self.world = _ChildProxy(self, "world")
        self.faults = _ChildProxy(self, "faults")
        return self

    def _request(self, *req: Any) -> Any:
        return self._child.request(*req)

    def _core_call(self, name: str, *args: Any, **kw: Any) -> Any:
        if self._core is not None:
            return getattr(self._core, name)(*args, **kw)
        return self._request("core", name, args, kw)

    def close(self) -> None:
        if self._core is not None:
            self._core.close()
            self._core = None
        self._child.close()

    def __enter__(self) -> "MockURController":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # fault injection and inspection (forwarded to the core)
    def disconnect(self, refuse_s: float = 0.0) -> None:
        """Drop every connection; refuse new ones for ``refuse_s`` real seconds."""
        self._core_call("disconnect", refuse_s)

    def protective_stop(self, reason: str = "injected protective stop") -> None:
        self._core_call("protective_stop", reason)

    def set_remote_control(self, enabled: bool) -> None:
        self._core_call("set_remote_control", enabled)

    def power_off(self) -> None:
        self._core_call("power_off")

    def freeze_stream(self, frozen: bool = True) -> None:
        self._core_call("freeze_stream", frozen)

    def silence(self, seconds: float | None) -> None:
        """No RTDE data for ``seconds`` of the controller's clock (sockets stay open)."""
        self._core_call("silence", seconds)

    def stats(self) -> dict[str, Any]:
        return self._core_call("stats")

    def record_send_times(self, enabled: bool = True) -> list[tuple[float, int]]:
        return self._core_call("record_send_times", enabled)

    def dashboard(self, command: str) -> str:
        """Answer a dashboard command as the server would (without a socket), for tests."""
        return self._core_call("dashboard_reply", command)
