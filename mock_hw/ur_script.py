"""The mock's stand-in for ur_rtde's control script (``rtde_control.script``).

ur_rtde does not send URScript per command: it uploads one control script on the
script port (30003) and then talks to it through RTDE registers.  This module
re-implements that script's register protocol in Python, one control cycle per
:meth:`ControlScript.step`, and turns each command into a call on the simulated
world (``mock_hw.world.ContactWorld`` API, docs/interfaces.md).

Protocol (ur_rtde 1.6.5, script ``rtde_control.script`` embedded in ``librtde.so``
and ``src/rtde_control_interface.cpp``: ``sendCommand``, ``sendClearCommand``):

* ``output_int_register_0`` is the handshake: the script writes 1 (ready) whenever
  the command register is 0, and 2 (done) when it has executed a command.  The client
  waits for 1, writes the command id to ``input_int_register_0`` with its arguments
  in ``input_double_register_0..`` / ``input_int_register_1..``, waits for 2, then
  writes 0 (clear).  The script only executes a command again after it saw 0.
* "Real-time" commands (force mode 6, speedJ 9, speedL 10, servoJ 11, watchdog 24,
  ...) are re-read every cycle while they sit in the register, and the script
  answers 1 (ready) instead of 2; the client does not wait for them.
* ``output_int_register_1`` and ``output_double_register_0..5`` carry results;
  ``output_int_register_2`` the asynchronous-operation status: bits 24..30 an
  operation id (incremented when an operation starts), 16..23 a write counter,
  bit 15 "running", bits 0..14 the progress (0 for a move in flight).
* While a synchronous move runs the script's main loop is blocked in ``movel`` and
  reads no register; a protective stop leaves the handshake at 1 without "done",
  which the client reports as a failed command (it sees ``safety_status_bits``).

Command ids used here, from the script's ``process_cmd``: 3 movel, 6 force_mode,
7 force_mode_stop, 8 zero_ftsensor, 10 speedl, 15 speed_stop, 17 set_payload,
26 get_steptime, 31 protective_stop, 33 stopl, 47 is_steady, 51 move_until_contact,
255 stop script; 35 (set watchdog) arms the RTDE watchdog, which stops the script when
``input_int_register_0`` gets no update for a period (24, the kick, is such an update).
Every other id is logged as "not supported by the mock" and answered "done" with
zero results so that the client does not hang for its 300 s timeout.
"""
from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

__all__ = ["ControlScript", "ForceGuard", "Registers", "find_force_guard", "WorldLike", "REALTIME_COMMANDS", "looks_like_control_script",
           "register_offset"]

log = logging.getLogger(__name__)

# The script's "realtime" list (main loop of rtde_control.script, ur_rtde 1.6.5).
REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

READY = 1
DONE = 2

CMD_MOVEL = 3
CMD_FORCE_MODE = 6
CMD_FORCE_MODE_STOP = 7
CMD_ZERO_FT = 8
CMD_SPEEDL = 10
CMD_WATCHDOG = 24
CMD_GET_STEPTIME = 26
CMD_SPEED_STOP = 15
CMD_SET_PAYLOAD = 17
CMD_PROTECTIVE_STOP = 31
CMD_STOPL = 33
CMD_SET_WATCHDOG = 35
CMD_IS_STEADY = 47
CMD_MOVE_UNTIL_CONTACT = 51
CMD_STOP_SCRIPT = 255

#: names of the commands the mock does not implement (for clearer log lines)
_OTHER_NAMES = {
    1: "movej", 2: "movej_ik", 4: "movel_fk", 9: "speedj", 11: "servoj", 12: "servoc", 16: "servo_stop",
    18: "teach_mode", 19: "end_teach_mode", 20: "force_mode_set_damping", 21: "force_mode_set_gain_scaling",
    25: "tool_contact", 27: "get_actual_joint_positions_history", 28: "get_target_waypoint", 29: "set_tcp",
    30: "get_inverse_kin", 34: "stopj", 36: "is_pose_within_safety_limits", 37: "is_joints_within_safety_limits",
    38: "get_joint_torques", 39: "pose_trans", 40: "get_tcp_offset", 41: "start_jog", 42: "stop_jog",
    43: "get_forward_kinematics", 44: "get_forward_kinematics_args", 45: "move_path", 46: "get_inverse_kin",
    52: "freedrive_mode", 53: "end_freedrive_mode", 54: "get_freedrive_status", 56: "ft_rtde_input_enable",
    57: "enable_external_ft_sensor", 58: "get_actual_tool_flange_pose", 59: "set_gravity",
    60: "get_inverse_kin_has_solution", 61: "get_inverse_kin_has_solution_args", 62: "start_contact_detection",
    63: "stop_contact_detection", 64: "read_contact_detection", 65: "set_target_payload", 66: "direct_torque",
    67: "get_mass_matrix", 68: "get_coriolis_and_centrifugal_torques", 69: "get_target_joint_accelerations",
    70: "get_jacobian", 71: "get_jacobian_time_derivative",
}


class WorldLike(Protocol):
    """The part of ``mock_hw.world.ContactWorld`` the controller uses (docs/interfaces.md)."""

    time_ns: int

    def advance_to(self, t_ns: int) -> None: ...
    def move_linear(self, pose: Any, speed_m_s: float, accel_m_s2: float) -> None: ...
    def speed_linear(self, twist: Any, accel_m_s2: float, duration_s: float = 0.0) -> None: ...
    def stop_linear(self, decel_m_s2: float) -> None: ...
    def force_mode(self, task_frame: Any, selection: Any, wrench: Any, limits: Any, mode: int = 2) -> None: ...
    def force_mode_stop(self) -> None: ...
    def zero_ft(self) -> None: ...
    def set_payload(self, mass_kg: float, cog_m: Any) -> None: ...
    def move_until_contact(self, twist: Any, accel_m_s2: float) -> None: ...
    def trigger_protective_stop(self, reason: str) -> None: ...
    def clear_protective_stop(self) -> None: ...
    def tcp_pose(self) -> Any: ...
    def tcp_speed(self) -> Any: ...
    def joint_positions(self) -> Any: ...
    def ur_tcp_wrench(self) -> Any: ...
    def motion_done(self) -> bool: ...
    def is_steady(self) -> bool: ...
    def robot_mode(self) -> int: ...
    def safety_mode(self) -> int: ...


@dataclass
class Registers:
    """The RTDE general purpose registers 0..47 (int and double, both directions)."""

    in_int: list[int] = field(default_factory=lambda: [0] * 48)
    #: world time (ns) of the last RTDE input package that wrote each int register (for the watchdog)
    in_int_written_ns: list[int] = field(default_factory=lambda: [0] * 48)
    in_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    out_int: list[int] = field(default_factory=lambda: [0] * 48)
    out_double: list[float] = field(default_factory=lambda: [0.0] * 48)


def looks_like_control_script(text: str) -> bool:
    """Whether an upload on the script port is ur_rtde's control script."""
    return "def rtde_control():" in text and "rtde_cmd()" in text and "process_cmd(cmd)" in text


@dataclass(frozen=True)
class ForceGuard:
    """A controller-side force ceiling found in an uploaded script (``drivers.ur_guard``'s thread).

    The mock reads the script as the controller would run it: the thread ``feelit_guard``
    started from the main program, its ceiling ``global feelit_guard_ceiling_n = <N>`` and the
    output int register it reports on. Each control cycle, when the magnitude of the arm's
    TCP force (``get_tcp_force()``, the world's ``ur_tcp_wrench``) exceeds the ceiling, the
    thread writes 2 to that register and halts the program.
    """

    ceiling_n: float
    register: int  #: output int register index before the script's register offset


_GUARD_CEILING = re.compile(r"^\s*global feelit_guard_ceiling_n\s*=\s*([0-9.]+)\s*$", re.MULTILINE)
_GUARD_REGISTER = re.compile(r"thread feelit_guard\(\):\s*\n\s*write_output_integer_register\((\d+) \+ reg_offset_int, 1\)")


def find_force_guard(text: str) -> ForceGuard | None:
    """The force guard of an uploaded control script, or None when it has none (or never starts it)."""
    c = _GUARD_CEILING.search(text)
    r = _GUARD_REGISTER.search(text)
    if c is None or r is None or re.search(r"^\s*\w+ = run feelit_guard\(\)\s*$", text, re.MULTILINE) is None:
        return None
    return ForceGuard(float(c.group(1)), int(r.group(1)))


def register_offset(text: str) -> int:
    """The register offset ur_rtde injected (0, or 24 with ``use_upper_range_registers``)."""
    m = re.search(r"global reg_offset_int\s*=\s*(\d+)", text)
    return int(m.group(1)) if m else 0


@dataclass
class _Blocking:
    name: str
    done: Callable[[], bool]
    is_motion: bool = True


class ControlScript:
    """One running instance of the control script; :meth:`step` is one control cycle.

    ``motion_allowed`` tells whether the arm can move now (powered, brakes released,
    safety normal); ``on_exit`` is called once when the script ends (stop command).
    """

    def __init__(self, world: WorldLike, regs: Registers, *, offset: int = 0,
                 motion_allowed: Callable[[], bool], on_exit: Callable[[str], None],
                 step_time_s: float = 0.002, guard: ForceGuard | None = None) -> None:
        self.world = world
        self.regs = regs
        self.off = offset
        self.motion_allowed = motion_allowed
        self.on_exit = on_exit
        self.step_time_s = step_time_s
        self.running = True
        self.commands_done = 0
        self._executing = False
        self._blocking: _Blocking | None = None
        self._async_active = False
        self._async_wr = 0
        self._async_op = 0
        self._last_force: tuple | None = None
        self._last_speed: tuple | None = None
        self._cog: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._unsupported_logged: set[int] = set()
        #: rtde_set_watchdog: stop the script when input_int_register_0 is not updated this often
        self._watchdog_period_ns: int | None = None
        #: the controller-side force ceiling thread, when the uploaded script starts one
        self.guard = guard
        #: the guard's peak observed TCP force magnitude (N), for tests
        self.guard_peak_n = 0.0
        if guard is not None:
            self._out_int(guard.register, 1)  # ARMED
        # script start: reset_async_progress(), then signal_ready()
        self._write_async(-1)
        self._out_int(0, READY)

    # ------------------------------------------------------------------ registers
    def _in_int(self, i: int) -> int:
        return self.regs.in_int[i + self.off]

    def _in_d(self, i: int) -> float:
        return self.regs.in_double[i + self.off]

    def _in_vec(self, i: int, n: int = 6) -> tuple[float, ...]:
        return tuple(self.regs.in_double[i + self.off:i + self.off + n])

    def _out_int(self, i: int, v: int) -> None:
        self.regs.out_int[i + self.off] = int(v)

    def _out_d(self, i: int, v: float) -> None:
        self.regs.out_double[i + self.off] = float(v)

    def _write_async(self, value: int) -> None:
        """``write_async_progress_register`` of the script (bit layout in the module doc)."""
        self._async_wr = (self._async_wr + 1) % 128
        if value == 0:
            self._async_op = (self._async_op + 1) % 128
        reg = self._async_wr * 65536 + self._async_op * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self._out_int(2, reg)

    def _async_started(self) -> None:
        self._async_active = True
        self._write_async(0)

    def _async_finished(self) -> None:
        self._async_active = False
        self._write_async(-1)

    # ------------------------------------------------------------------ main loop
    def stop(self, reason: str) -> None:
        """End the script (stop command, dashboard ``stop``, new upload)."""
        if not self.running:
            return
        self.running = False
        self._blocking = None
        if self._async_active:
            self._async_finished()
        self._last_force = self._last_speed = None
        self.on_exit(reason)

    def step(self) -> None:
        """One control cycle (the script's ``while keep_running`` body up to ``sync()``)."""
        if not self.running:
            return
        g = self.guard
        if g is not None:
            f = self.world.ur_tcp_wrench()
            fn = float((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]) ** 0.5)
            self.guard_peak_n = max(self.guard_peak_n, fn)
            if fn > g.ceiling_n:
                self._out_int(g.register, 2)  # TRIPPED
                log.warning("mock UR script: feelit guard: TCP force %.1f N over the ceiling %.1f N, halting",
                            fn, g.ceiling_n)
                self.stop(f"feelit guard: TCP force {fn:.1f} N over the ceiling {g.ceiling_n:.1f} N")
                return
        wd = self._watchdog_period_ns
        if wd is not None and self.world.time_ns - self.regs.in_int_written_ns[self.off] > wd:
            log.warning("mock UR script: RTDE watchdog: no input update for %.0f ms, stopping the program",
                        (self.world.time_ns - self.regs.in_int_written_ns[self.off]) * 1e-6)
            self.stop("RTDE watchdog")
            return
        if self._async_active and self._blocking is None and self.world.motion_done():
            self._async_finished()
        b = self._blocking
        if b is not None:
            if not self.motion_allowed() and b.is_motion:
                # the move was interrupted by the safety system: no "done" for it
                log.info("mock UR script: %s interrupted (arm stopped by safety system or power)", b.name)
                self._blocking = None
                self._executing = True
                return
            if not b.done():
                return
            self._blocking = None
            self._signal_done()
            return
        cmd = self._in_int(0)
        if cmd in REALTIME_COMMANDS:
            self._realtime(cmd)
            self._out_int(0, READY)
        elif cmd == 0:
            self._executing = False
            self._out_int(0, READY)
        elif not self._executing:
            self._executing = True
            self._process(cmd)

    def _signal_done(self) -> None:
        self.commands_done += 1
        self._out_int(0, DONE)

    def _refuse_motion(self, name: str) -> bool:
        if self.motion_allowed():
            return False
        log.warning("mock UR script: %s refused: the arm cannot move (safety stop or not powered)", name)
        return True

    # ------------------------------------------------------------------ commands
    def _realtime(self, cmd: int) -> None:
        if cmd == CMD_FORCE_MODE:
            args = (self._in_vec(0), tuple(self._in_int(i) for i in range(2, 8)), self._in_vec(6),
                    self._in_vec(12), self._in_int(1))
            if args != self._last_force and self.motion_allowed():
                self._last_force = args
                frame, sel, wrench, limits, mode = args
                try:
                    self.world.force_mode(list(frame), list(sel), list(wrench), list(limits), mode)
                except ValueError as e:  # e.g. a force-mode type the world does not simulate
                    log.warning("mock UR script: force_mode not supported by the mock: %s", e)
        elif cmd == CMD_SPEEDL:
            args = (self._in_vec(0), self._in_d(6))
            if args != self._last_speed and self.motion_allowed():
                self._last_speed = args
                # the script's speed thread repeats speedl(xd, a, t) until speed_stop: continuous
                self.world.speed_linear(list(args[0]), args[1], 0.0)
        elif cmd == CMD_GET_STEPTIME:
            self._out_d(0, self.step_time_s)
        elif cmd == CMD_WATCHDOG:
            pass
        else:
            self._unsupported(cmd)

    def _unsupported(self, cmd: int) -> None:
        if cmd not in self._unsupported_logged:
            self._unsupported_logged.add(cmd)
            log.warning("mock UR script: command %d (%s) not supported by the mock; answered with zeros",
                        cmd, _OTHER_NAMES.get(cmd, "unknown"))

    def _process(self, cmd: int) -> None:
        w = self.world
        if cmd == CMD_STOP_SCRIPT:
            log.info("mock UR script: received stop script")
            self.stop("stopScript")
            return
        if cmd == CMD_MOVEL:
            pose, vel, acc, asynchronous = self._in_vec(0), self._in_d(6), self._in_d(7), self._in_int(1)
            if self._refuse_motion("movel"):
                return
            self._last_speed = None
            if self._async_active:
                self._async_finished()  # stop_async_move()
            w.move_linear(list(pose), vel, acc)
            if asynchronous == 1:
                self._async_started()
                self._signal_done()
            else:
                self._blocking = _Blocking("movel", w.motion_done)
            return
        if cmd == CMD_MOVE_UNTIL_CONTACT:
            xd, acc = self._in_vec(0), self._in_d(12)
            if self._refuse_motion("move_until_contact"):
                return
            self._last_speed = None
            w.move_until_contact(list(xd), acc)
            self._blocking = _Blocking("move_until_contact", w.motion_done)
            return
        if cmd == CMD_STOPL:
            decel, asynchronous = self._in_d(0), self._in_int(1)
            if self._async_active:
                self._async_finished()
            self._last_speed = None
            w.stop_linear(decel if decel > 0 else 10.0)
            if asynchronous == 1:
                self._signal_done()
            else:
                self._blocking = _Blocking("stopl", w.motion_done, is_motion=False)
            return
        if cmd == CMD_SPEED_STOP:
            decel = self._in_d(0)
            self._last_speed = None
            w.stop_linear(decel if decel > 0 else 10.0)
            self._signal_done()
            return
        if cmd == CMD_FORCE_MODE_STOP:
            self._last_force = None
            w.force_mode_stop()
            w.stop_linear(10.0)  # the script follows end_force_mode() with stopl(10)
            self._signal_done()
            return
        if cmd == CMD_ZERO_FT:
            w.zero_ft()
            self._signal_done()
            return
        if cmd == CMD_SET_PAYLOAD:
            mass = self._in_d(0)
            cog = self._in_vec(1, 3)
            if any(cog):
                self._cog = (cog[0], cog[1], cog[2])
            # all-zero cog means "keep the current cog" (script: get_target_payload_cog())
            w.set_payload(mass, list(self._cog))
            self._signal_done()
            return
        if cmd == CMD_IS_STEADY:
            self._out_int(1, 1 if w.is_steady() else 0)
            self._signal_done()
            return
        if cmd == CMD_PROTECTIVE_STOP:
            w.trigger_protective_stop("triggerProtectiveStop() from the client")
            self._signal_done()
            return
        if cmd == CMD_SET_WATCHDOG:
            hz = self._in_d(0)
            if hz > 0:
                self._watchdog_period_ns = int(1e9 / hz)
                self.regs.in_int_written_ns[self.off] = self.world.time_ns
                log.info("mock UR script: RTDE watchdog armed at %g Hz (action: stop)", hz)
            self._signal_done()
            return
        self._unsupported(cmd)
        for i in range(6):
            self._out_d(i, 0.0)
        self._out_int(1, 0)
        self._signal_done()
