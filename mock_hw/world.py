"""The simulated contact world behind every mock device.

A rigid tool tip (the UR's TCP) follows commanded motion with speed and
acceleration limits, under UR controller semantics (``moveL``, ``speedL``,
``stopL``, ``force_mode``, ``moveUntilContact``, protective stops), above a
horizontal surface with rectangular material patches.

Physics (SI units, base frame, surface normal +z):

* Normal force: penalty contact, ``Fn = k * penetration + c * penetration_rate``
  (clamped at 0), penetration measured from the patch's surface height.
* Tangential force: Coulomb stick-slip with a tangential compliance (a soft
  probe tip): while sticking, the tip's contact point is anchored and
  ``Ft = -kt * (tip - anchor)`` grows with the tool's travel; when
  ``|Ft| > mu_s * Fn`` the contact slips and the force drops to the kinetic level
  ``mu_k * Fn`` (the anchor is dragged behind the tip); it sticks again when the
  tool's tangential speed falls below ``stick_speed_m_s``.  So a drag shows the
  textbook trace: a stick ramp, a static peak at slip onset, a kinetic plateau.
* Force mode (UR ``force_mode`` type 2, frame not transformed): on compliant
  axes of the task frame the TCP velocity is ``gain * (target - applied)``
  clipped to the axis' speed limit, where ``applied`` is the force the robot
  applies to the environment (minus the contact force on the tool) -- a
  proportional force servo on the noise-free contact force (the real controller
  filters its sensor); non-compliant axes follow the commanded motion
  (``speedL``/``moveL``).
* Sensors: the external F/T sensor at the flange (sensor frame = tool frame,
  its origin ``tool_length_m`` behind the TCP along tool z) sees the contact
  wrench plus the tool's gravity, a bias, a linear drift and Gaussian noise; the
  arm's built-in TCP sensor (base frame) sees the contact force plus any payload
  mismatch, its own bias (zeroed by ``zero_ft``) and larger noise.
* Safety: a contact force above ``protective_stop_force_n`` puts the world into
  protective stop: the tool stops dead, force mode ends, motion commands are
  ignored until :meth:`ContactWorld.clear_protective_stop`.

Poses are UR-style ``(x, y, z, rx, ry, rz)`` (m, rotation vector rad).  All
public methods take one internal lock, so the world can be shared by a mock
controller thread and mock sensor threads.  Given a seed and a sequence of
calls, everything (noise included) is reproducible.
"""
from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.types import RobotMode, SafetyMode

__all__ = ["Patch", "WorldConfig", "ContactWorld"]

_DOWN_ROTVEC = (math.pi, 0.0, 0.0)  # tool z axis pointing down at the surface


# ---------------------------------------------------------------------- unit quaternions (x, y, z, w)
# Plain-float arithmetic: the world turns the tool every 1 ms sub-step while a moveL rotates it, and
# scipy's Rotation costs tens of microseconds a call there (the mock controller's whole budget).
Quat = tuple[float, float, float, float]


def _q_from_rotvec(rv: Sequence[float]) -> Quat:
    x, y, z = float(rv[0]), float(rv[1]), float(rv[2])
    a = math.sqrt(x * x + y * y + z * z)
    # sin(a/2)/a by its series below 1e-6 rad (exact to double precision there)
    k = 0.5 - a * a / 48.0 if a < 1e-6 else math.sin(0.5 * a) / a
    return (x * k, y * k, z * k, math.cos(0.5 * a))


def _q_mul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def _q_conj(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], q[3])


def _q_to_rotvec(q: Quat) -> np.ndarray:
    """The rotation vector of ``q`` with angle in [0, pi] (as scipy's ``as_rotvec``)."""
    x, y, z, w = q
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    a = 2.0 * math.atan2(s, w)
    k = 2.0 + a * a / 12.0 if s < 1e-6 else a / s  # a / sin(a/2) by its series near 0
    return np.array([x * k, y * k, z * k])


def _q_to_matrix(q: Quat) -> np.ndarray:
    x, y, z, w = q
    n = x * x + y * y + z * z + w * w
    x, y, z, w = (v / math.sqrt(n) for v in (x, y, z, w))
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class Patch:
    """A rectangular material patch on the surface (base frame, metres)."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    static_mu: float
    kinetic_mu: float
    name: str = ""
    #: the patch's top above the base surface (a step the tool can run into)
    height_m: float = 0.0

    def __post_init__(self) -> None:
        if not (self.x_min_m < self.x_max_m and self.y_min_m < self.y_max_m):
            raise ValueError(f"patch {self.name!r}: empty rectangle")
        if not (0 <= self.kinetic_mu <= self.static_mu):
            raise ValueError(f"patch {self.name!r}: need 0 <= kinetic_mu <= static_mu, "
                             f"got {self.kinetic_mu} and {self.static_mu}")

    def contains(self, x: float, y: float) -> bool:
        return self.x_min_m <= x < self.x_max_m and self.y_min_m <= y < self.y_max_m


def _vec(n: int, value: Sequence[float]) -> tuple[float, ...]:
    t = tuple(float(v) for v in value)
    if len(t) != n:
        raise ValueError(f"expected {n} values, got {len(t)}")
    return t


@dataclass(frozen=True)
class WorldConfig:
    """Parameters of the simulated world (SI units; defaults: a soft probe tip on a table)."""

    surface_z_m: float = 0.0
    patches: tuple[Patch, ...] = ()
    #: friction outside every patch
    default_static_mu: float = 0.5
    default_kinetic_mu: float = 0.4
    normal_stiffness_n_m: float = 20_000.0
    normal_damping_n_s_m: float = 40.0
    #: tangential compliance of the tip: 10 N * mu_s 0.5 sticks for 8.3 mm of travel
    tangential_stiffness_n_m: float = 600.0
    #: a sliding contact sticks again below this tangential tool speed
    stick_speed_m_s: float = 2e-4
    gravity_m_s2: float = 9.81
    tool_mass_kg: float = 0.4
    #: tool centre of mass in the sensor (tool) frame
    tool_cog_m: tuple[float, float, float] = (0.0, 0.0, 0.04)
    #: distance from the sensor origin to the TCP along the tool z axis
    tool_length_m: float = 0.10
    # external F/T sensor (sensor frame): bias, drift per second, white noise std per axis
    ft_bias: tuple[float, ...] = (1.2, -0.7, 2.5, 0.03, -0.02, 0.01)
    ft_drift_per_s: tuple[float, ...] = (0.004, -0.003, 0.006, 1e-4, -1e-4, 5e-5)
    ft_noise_force_n: float = 0.05
    ft_noise_torque_nm: float = 0.002
    # the arm's built-in TCP sensor (base frame)
    ur_bias: tuple[float, ...] = (3.0, -2.0, 4.0, 0.1, -0.1, 0.05)
    ur_noise_force_n: float = 1.5
    ur_noise_torque_nm: float = 0.05
    protective_stop_force_n: float = 150.0
    # motion limits (the controller clips commands to these)
    max_speed_m_s: float = 1.0
    max_accel_m_s2: float = 5.0
    max_angular_speed_rad_s: float = 3.0
    max_angular_accel_rad_s2: float = 10.0
    #: force-mode proportional gain (m/s per N of force error)
    force_mode_gain_m_s_n: float = 0.005
    force_mode_gain_rad_s_nm: float = 0.05
    #: contact force that ends ``move_until_contact``
    contact_detect_force_n: float = 5.0
    contact_stop_decel_m_s2: float = 5.0
    initial_pose: tuple[float, ...] = (0.4, 0.0, 0.2, *_DOWN_ROTVEC)
    #: largest internal integration step
    substep_s: float = 0.001

    def __post_init__(self) -> None:
        for name, n in (("ft_bias", 6), ("ft_drift_per_s", 6), ("ur_bias", 6), ("initial_pose", 6), ("tool_cog_m", 3)):
            object.__setattr__(self, name, _vec(n, getattr(self, name)))
        object.__setattr__(self, "patches", tuple(self.patches))
        if not 0 <= self.default_kinetic_mu <= self.default_static_mu:
            raise ValueError("need 0 <= default_kinetic_mu <= default_static_mu")
        for name in ("normal_stiffness_n_m", "tangential_stiffness_n_m", "max_speed_m_s", "max_accel_m_s2",
                     "substep_s", "force_mode_gain_m_s_n", "protective_stop_force_n"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WorldConfig.{name} must be positive, got {getattr(self, name)}")
        # explicit force servo with damping feed-through: keep the loop stable
        if self.force_mode_gain_m_s_n * self.normal_stiffness_n_m * self.substep_s >= 1.0:
            raise ValueError("force-mode gain * stiffness * substep >= 1: the simulated servo would be unstable")

    def replace(self, **changes: object) -> "WorldConfig":
        return dataclasses.replace(self, **changes)


@dataclass
class _Motion:
    kind: str = "idle"  # idle | move | speed | stop | until_contact
    target: np.ndarray | None = None  # move: pose (6,)
    target_rot: Quat | None = None
    speed: float = 0.0
    accel: float = 0.0
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    t_end_ns: int | None = None  # speed with a duration
    start_dist: float = 0.0
    #: move: the orientation has reached the target (snapped to it): no rotation work per sub-step
    rot_done: bool = False


class ContactWorld:
    """The simulated arm + tool + surface (see the module docstring for the physics)."""

    def __init__(self, config: WorldConfig | None = None, *, seed: int = 0, start_ns: int = 0) -> None:
        self.config = cfg = config or WorldConfig()
        self._lock = threading.RLock()
        self._rng = np.random.default_rng(seed)
        self._t_ns = int(start_ns)
        self._t0_ns = int(start_ns)
        p = np.array(cfg.initial_pose, dtype=float)
        self._pos = p[:3].copy()
        self._rot: Quat = _q_from_rotvec(p[3:])
        self._R = _q_to_matrix(self._rot)
        self._rotvec = p[3:].copy()
        self._v = np.zeros(6)
        self._motion = _Motion()
        # force mode
        self._fm = False
        self._fm_R = np.eye(3)
        self._fm_sel = np.zeros(6, dtype=bool)
        self._fm_wrench = np.zeros(6)
        self._fm_limits = np.zeros(6)
        # contact
        self._in_contact = False
        self._sliding = False
        self._anchor = np.zeros(2)
        self._f_contact = np.zeros(3)  # on the tool, base frame
        self._contact_detected = False
        # safety
        self._pstop = False
        self._pstop_reason = ""
        # payload and built-in sensor zero
        self._payload_kg = cfg.tool_mass_kg
        self._ur_zero = np.zeros(6)
        self._gravity_base = np.array([0.0, 0.0, -cfg.tool_mass_kg * cfg.gravity_m_s2])
        self._ft_bias = np.array(cfg.ft_bias)
        self._ft_drift = np.array(cfg.ft_drift_per_s)
        self._ur_bias = np.array(cfg.ur_bias)
        self._ft_noise = np.array([cfg.ft_noise_force_n] * 3 + [cfg.ft_noise_torque_nm] * 3)
        self._ur_noise = np.array([cfg.ur_noise_force_n] * 3 + [cfg.ur_noise_torque_nm] * 3)
        self._fm_identity = True
        self._gains = np.array([cfg.force_mode_gain_m_s_n] * 3 + [cfg.force_mode_gain_rad_s_nm] * 3)

    # ------------------------------------------------------------------ time
    @property
    def time_ns(self) -> int:
        return self._t_ns

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` seconds (in sub-steps of at most ``substep_s``)."""
        self.advance_to(self._t_ns + int(round(dt_s * 1e9)))

    def advance_to(self, t_ns: int) -> None:
        """Advance to ``t_ns`` (no-op if that is not in the future)."""
        with self._lock:
            span = int(t_ns) - self._t_ns
            if span <= 0:
                return
            sub_ns = int(round(self.config.substep_s * 1e9))
            n = -(-span // sub_ns)
            base = self._t_ns
            for i in range(1, n + 1):
                t_i = base + span * i // n
                self._step((t_i - self._t_ns) * 1e-9)
                self._t_ns = t_i

    # ------------------------------------------------------------------ commands
    def move_linear(self, pose: Sequence[float], speed_m_s: float, accel_m_s2: float) -> bool:
        """Start a linear move to ``pose`` (UR moveL). Returns False if ignored (protective stop)."""
        target = np.array(_vec(6, pose))
        if not speed_m_s > 0:
            raise ValueError(f"moveL speed must be positive, got {speed_m_s} m/s")
        with self._lock:
            if self._pstop:
                return False
            sp, ac = self._clip_speed(speed_m_s), self._clip_accel(accel_m_s2)
            self._motion = _Motion("move", target=target, target_rot=_q_from_rotvec(target[3:]),
                                   speed=sp, accel=ac, start_dist=float(np.linalg.norm(target[:3] - self._pos)))
            return True

    def speed_linear(self, twist: Sequence[float], accel_m_s2: float, duration_s: float = 0.0) -> bool:
        """Accelerate to the constant TCP velocity ``twist`` (UR speedL); ``duration_s > 0`` stops after it."""
        tw = np.array(_vec(6, twist))
        with self._lock:
            if self._pstop:
                return False
            tw[:3] = self._clip_vec(tw[:3], self.config.max_speed_m_s)
            tw[3:] = self._clip_vec(tw[3:], self.config.max_angular_speed_rad_s)
            t_end = self._t_ns + int(duration_s * 1e9) if duration_s > 0 else None
            self._motion = _Motion("speed", twist=tw, accel=self._clip_accel(accel_m_s2), t_end_ns=t_end)
            return True

    def stop_linear(self, decel_m_s2: float = 2.0) -> bool:
        """Decelerate to rest (UR stopL)."""
        with self._lock:
            if self._pstop:
                return False
            self._motion = _Motion("stop", accel=self._clip_accel(decel_m_s2))
            return True

    def move_until_contact(self, twist: Sequence[float], accel_m_s2: float = 0.5) -> bool:
        """Start moving at ``twist`` until the contact force exceeds ``contact_detect_force_n``."""
        tw = np.array(_vec(6, twist))
        with self._lock:
            if self._pstop:
                return False
            tw[:3] = self._clip_vec(tw[:3], self.config.max_speed_m_s)
            tw[3:] = self._clip_vec(tw[3:], self.config.max_angular_speed_rad_s)
            self._contact_detected = False
            self._motion = _Motion("until_contact", twist=tw, accel=self._clip_accel(accel_m_s2))
            return True

    def force_mode(self, task_frame: Sequence[float], selection: Sequence[int], wrench: Sequence[float],
                   limits: Sequence[float], mode: int = 2) -> bool:
        """Enter or update force mode (UR force_mode). Only type 2 (frame not transformed) is simulated."""
        if mode != 2:
            raise ValueError(f"force mode type {mode} is not simulated (only type 2, frame not transformed)")
        tf = np.array(_vec(6, task_frame))
        sel = np.array(_vec(6, selection)) != 0
        w = np.array(_vec(6, wrench))
        lim = np.abs(np.array(_vec(6, limits)))
        with self._lock:
            if self._pstop:
                return False
            self._fm = True
            self._fm_R = Rotation.from_rotvec(tf[3:]).as_matrix()
            self._fm_identity = bool(np.allclose(self._fm_R, np.eye(3), rtol=0, atol=1e-15))
            self._fm_sel, self._fm_wrench, self._fm_limits = sel, w, lim
            return True

    def force_mode_stop(self) -> None:
        """Leave force mode (UR end_force_mode); the arm holds where it is."""
        with self._lock:
            self._fm = False

    def zero_ft(self) -> None:
        """Zero the arm's built-in sensor at its present (noise-free) reading."""
        with self._lock:
            self._ur_zero = self._ur_true()

    def set_payload(self, mass_kg: float, cog_m: Sequence[float] | None = None) -> None:
        if not mass_kg >= 0:
            raise ValueError(f"payload mass must be >= 0, got {mass_kg}")
        with self._lock:
            self._payload_kg = float(mass_kg)

    def trigger_protective_stop(self, reason: str = "triggered") -> None:
        with self._lock:
            self._enter_pstop(reason)

    def clear_protective_stop(self) -> None:
        with self._lock:
            self._pstop = False
            self._pstop_reason = ""
            self._motion = _Motion()

    # ------------------------------------------------------------------ state
    def tcp_pose(self) -> np.ndarray:
        with self._lock:
            return np.concatenate([self._pos, self._rotvec])

    def tcp_speed(self) -> np.ndarray:
        with self._lock:
            return self._v.copy()

    def joint_positions(self) -> np.ndarray:
        """A smooth deterministic stand-in for inverse kinematics (rad)."""
        with self._lock:
            x, y, z = self._pos
            rx, ry, rz = self._rotvec
            r = math.hypot(x, y)
            return np.array([math.atan2(y, x), -1.2 + 1.5 * z - 0.8 * r, 1.6 - 2.0 * r + 0.5 * z,
                             -1.5 + 0.3 * rx, 1.57 + 0.3 * ry, 0.2 * rz + 0.1 * math.atan2(y, x)])

    def contact_wrench(self) -> np.ndarray:
        """Noise-free contact wrench on the tool at the TCP, base frame (N, Nm; point contact: no torque)."""
        with self._lock:
            return np.concatenate([self._f_contact, np.zeros(3)])

    def ft_wrench(self) -> np.ndarray:
        """What the external F/T sensor measures now (sensor frame; includes bias, drift, noise)."""
        cfg = self.config
        with self._lock:
            Rt = self._R.T
            f_c = (Rt @ self._f_contact).tolist()
            g_s = (Rt @ self._gravity_base).tolist()
            L = cfg.tool_length_m
            cx, cy, cz = cfg.tool_cog_m
            # tau = tip x f_contact + cog x gravity (tip = (0, 0, L) in the sensor frame)
            w = np.array([f_c[0] + g_s[0], f_c[1] + g_s[1], f_c[2] + g_s[2],
                          -L * f_c[1] + cy * g_s[2] - cz * g_s[1],
                          L * f_c[0] + cz * g_s[0] - cx * g_s[2],
                          cx * g_s[1] - cy * g_s[0]])
            dt = (self._t_ns - self._t0_ns) * 1e-9
            w += self._ft_bias + self._ft_drift * dt
            return w + self._rng.standard_normal(6) * self._ft_noise

    def ur_tcp_wrench(self) -> np.ndarray:
        """What the arm's built-in sensor reports (RTDE actual_TCP_force: base frame, at the TCP)."""
        cfg = self.config
        with self._lock:
            w = self._ur_true() - self._ur_zero
            return w + self._rng.standard_normal(6) * self._ur_noise

    def motion_done(self) -> bool:
        with self._lock:
            m = self._motion.kind
            return m == "idle" or (m == "stop" and not self._v.any())

    def is_steady(self) -> bool:
        with self._lock:
            return self._motion.kind in ("idle", "stop") and float(np.abs(self._v).max()) < 1e-4

    @property
    def in_force_mode(self) -> bool:
        return self._fm

    def robot_mode(self) -> int:
        return int(RobotMode.RUNNING)

    def safety_mode(self) -> int:
        return int(SafetyMode.PROTECTIVE_STOP if self._pstop else SafetyMode.NORMAL)

    @property
    def protective_stop_reason(self) -> str:
        return self._pstop_reason

    @property
    def in_contact(self) -> bool:
        return self._in_contact

    @property
    def sliding(self) -> bool:
        return self._sliding

    @property
    def contact_detected(self) -> bool:
        return self._contact_detected

    def patch_at(self, x: float, y: float) -> Patch | None:
        """The patch under ``(x, y)`` (last listed wins), or None for the default material."""
        for p in reversed(self.config.patches):
            if p.contains(x, y):
                return p
        return None

    def friction_at(self, x: float, y: float) -> tuple[float, float]:
        """True ``(static_mu, kinetic_mu)`` at ``(x, y)``."""
        p = self.patch_at(x, y)
        if p is None:
            return self.config.default_static_mu, self.config.default_kinetic_mu
        return p.static_mu, p.kinetic_mu

    def surface_z_at(self, x: float, y: float) -> float:
        p = self.patch_at(x, y)
        return self.config.surface_z_m + (p.height_m if p is not None else 0.0)

    # ------------------------------------------------------------------ internals
    def _clip_speed(self, s: float) -> float:
        return min(abs(float(s)), self.config.max_speed_m_s)

    def _clip_accel(self, a: float) -> float:
        a = abs(float(a))
        return min(a, self.config.max_accel_m_s2) if a > 0 else self.config.max_accel_m_s2

    @staticmethod
    def _clip_vec(v: np.ndarray, vmax: float) -> np.ndarray:
        n = float(np.linalg.norm(v))
        return v * (vmax / n) if n > vmax else v

    def _ur_true(self) -> np.ndarray:
        cfg = self.config
        mismatch = (cfg.tool_mass_kg - self._payload_kg) * cfg.gravity_m_s2
        f = self._f_contact + np.array([0.0, 0.0, -mismatch])
        return np.concatenate([f, np.zeros(3)]) + self._ur_bias

    def _enter_pstop(self, reason: str) -> None:
        self._pstop = True
        self._pstop_reason = reason
        self._fm = False
        self._v[:] = 0.0
        self._motion = _Motion()

    @staticmethod
    def _brake_speed(dist: float, a: float, dt: float) -> float:
        """Largest speed from which steps of ``a * dt`` less per step stop within ``dist``."""
        adt = a * dt
        return adt * (math.sqrt(0.25 + 2.0 * dist / (adt * dt)) - 0.5)

    @staticmethod
    def _ramp(v: np.ndarray, v_des: np.ndarray, a: float, dt: float) -> np.ndarray:
        dv = v_des - v
        n = math.sqrt(float(dv @ dv))
        lim = a * dt
        return v_des.copy() if n <= lim else v + dv * (lim / n)

    def _commanded_velocity(self, dt: float) -> np.ndarray:
        """The velocity the position-control trajectory asks for this sub-step."""
        m = self._motion
        cfg = self.config
        v = self._v
        if m.kind == "move":
            assert m.target is not None and m.target_rot is not None
            d = m.target[:3] - self._pos
            dist = float(np.linalg.norm(d))
            if dist > 1e-9:
                s = min(m.speed, self._brake_speed(dist, m.accel, dt))
                lin = self._ramp(v[:3], d * (s / dist), m.accel, dt)
                if float(np.linalg.norm(lin)) * dt >= dist:
                    lin = d / dt  # land exactly on the target (the speed is tiny by now)
            else:
                lin = np.zeros(3)
            if m.rot_done or np.array_equal(m.target[3:], self._rotvec):
                r_err, ang_d = None, 0.0  # the usual case: orientation already right
            else:
                r_err = _q_to_rotvec(_q_mul(m.target_rot, _q_conj(self._rot)))
                ang_d = float(np.linalg.norm(r_err))
                if ang_d <= 1e-9:
                    # arrived (to rounding): snap once, so the rest of the move does no rotation
                    # arithmetic (a turn ends in about a second; the move's translation may go on)
                    self._set_rot(m.target_rot)
                    m.rot_done = True
                    r_err, ang_d = None, 0.0
            if r_err is not None and ang_d > 1e-9:
                w = min(cfg.max_angular_speed_rad_s, self._brake_speed(ang_d, cfg.max_angular_accel_rad_s2, dt))
                ang = self._ramp(v[3:], r_err * (w / ang_d), cfg.max_angular_accel_rad_s2, dt)
                if float(np.linalg.norm(ang)) * dt >= ang_d:
                    ang = r_err / dt
            else:
                ang = np.zeros(3)
            if dist <= 1e-7 and ang_d <= 1e-7:
                self._pos = m.target[:3].copy()
                self._set_rot(m.target_rot)
                self._motion = _Motion()
                return np.zeros(6)
            return np.concatenate([lin, ang])
        if m.kind in ("speed", "until_contact"):
            if m.t_end_ns is not None and self._t_ns >= m.t_end_ns:
                self._motion = m = _Motion("stop", accel=m.accel)
            else:
                return np.concatenate([self._ramp(v[:3], m.twist[:3], m.accel, dt),
                                       self._ramp(v[3:], m.twist[3:], cfg.max_angular_accel_rad_s2, dt)])
        if m.kind == "stop":
            out = np.concatenate([self._ramp(v[:3], np.zeros(3), m.accel, dt),
                                  self._ramp(v[3:], np.zeros(3), cfg.max_angular_accel_rad_s2, dt)])
            if not out.any():
                self._motion = _Motion()
            return out
        # idle: hold position
        return np.zeros(6)

    def _set_rot(self, rot: Quat) -> None:
        self._rot = rot
        self._R = _q_to_matrix(rot)
        self._rotvec = _q_to_rotvec(rot)

    def _step(self, dt: float) -> None:
        cfg = self.config
        if not self._pstop:
            v = self._commanded_velocity(dt)
            if self._fm:
                R = self._fm_R
                ident = self._fm_identity
                v_t = v if ident else np.concatenate([R.T @ v[:3], R.T @ v[3:]])
                f_t = self._f_contact if ident else R.T @ self._f_contact
                err = self._fm_wrench.copy()
                err[:3] += f_t  # target minus applied, applied = -contact force on the tool
                servo = np.clip(self._gains * err, -self._fm_limits, self._fm_limits)
                v_t = np.where(self._fm_sel, servo, v_t)
                v = v_t if ident else np.concatenate([R @ v_t[:3], R @ v_t[3:]])
            self._v = v
            self._pos = self._pos + v[:3] * dt
            if v[3:].any():
                self._set_rot(_q_mul(_q_from_rotvec(v[3:] * dt), self._rot))
        self._update_contact()
        f_mag = math.sqrt(float(self._f_contact @ self._f_contact))
        if f_mag > cfg.protective_stop_force_n and not self._pstop:
            self._enter_pstop(f"contact force {f_mag:.1f} N above {cfg.protective_stop_force_n:.0f} N")
        if self._motion.kind == "until_contact" and f_mag >= cfg.contact_detect_force_n:
            self._contact_detected = True
            self._motion = _Motion("stop", accel=cfg.contact_stop_decel_m_s2)

    def _update_contact(self) -> None:
        cfg = self.config
        x, y, z = self._pos
        pen = self.surface_z_at(x, y) - z
        if pen <= 0.0:
            self._in_contact = False
            self._sliding = False
            self._f_contact = np.zeros(3)
            return
        fn = max(0.0, cfg.normal_stiffness_n_m * pen - cfg.normal_damping_n_s_m * self._v[2])
        p_xy = self._pos[:2]
        if not self._in_contact:
            self._in_contact = True
            self._sliding = False
            self._anchor = p_xy.copy()
        mu_s, mu_k = self.friction_at(x, y)
        kt = cfg.tangential_stiffness_n_m
        disp = p_xy - self._anchor
        dn = math.hypot(disp[0], disp[1])
        if not self._sliding and kt * dn > mu_s * fn:
            self._sliding = True
        if self._sliding:
            if math.hypot(self._v[0], self._v[1]) < cfg.stick_speed_m_s:
                self._sliding = False  # re-sticks where it is, at the present spring force
            elif dn > 0.0:
                d_lim = mu_k * fn / kt
                self._anchor = p_xy - disp * (d_lim / dn)
                disp = p_xy - self._anchor
        ft = -kt * disp
        self._f_contact = np.array([ft[0], ft[1], fn])
