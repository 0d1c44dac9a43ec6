"""An independent probe-trace generator for extract_friction (not the project's simulated cell).

Used by ``bench/bench_friction.py`` and ``tests/probe/test_friction_hard.py``. Its contact physics
is its own, written from the probe's physical picture rather than from ``mock_hw``:

* **Normal force**: force control holds ``Fn`` to a few percent, so ``Fn(t) = F0 (1 + a sin(2 pi f t + p)
  + a/3 sin(2 pi 2.7 f t + q))`` with ``a`` 1..5 % and ``f`` 1..10 Hz, times a load envelope (0.3 s
  ramp in, 0.2 s ramp out). A *contact-loss* span (a gap in the surface) takes ``Fn`` to zero over a
  travel span with 0.3 mm edges; after it the force controller overshoots by 20 % and settles in 50 ms.
* **Tangential force**: a tip spring of stiffness ``kt`` (300..3000 N/m) between the tool and a contact
  point. Stuck while ``|kt (s - y)| < mu_s Fn``; past that it slips and the spring force rings down
  (second order, tip resonance 30..80 Hz, damping ratio 0.3) to the kinetic level
  ``mu_k Fn (1 + r sin(2 pi s / lam + p))``: a stick-slip ripple of ``r`` 0..4 % at a spatial period of
  0.5..3 mm. The contact re-sticks when the tool reverses and reloads from zero after a contact loss.
  The ratio at the slip sample is exactly ``mu_s`` and the sliding mean is ``mu_k`` (the ripple
  averages out to < 1e-3 over the kinetic window).
* **Motion**: trapezoidal drag of 30 mm at 10 mm/s (500 mm/s^2), with a 0.05 mm sideways wander and an
  orientation wobble of 0.3..1.5 deg (arm compliance), which moves tool gravity in the sensor frame.
* **Sensor**: flange sensor rotated in the TCP frame (any angle about z, 0..5 deg tilt), raw wrench =
  force ON the tool in the sensor frame, tool weight (0.2..1.5 kg, cog 30..80 mm out) included, bias
  +-4 N (+-0.2 Nm) per axis, linear drift up to 0.03 N/s, white noise; 1 kHz. Or the UR built-in
  sensor: base frame, 500 Hz, 1.5 N noise.
* **Host stamps**: receive time = sample time + 0.2 ms + exponential(0.3 ms) latency, occasional 2..4 ms
  stalls, made monotonic (a receive order); poses at 500 Hz with their own jitter. The event windows
  are host stamps of the routine's phase changes (drag window opens 5 ms before the tool moves).
* **Surface**: flat, or sloped by ``slope_deg`` about base y (the normal is tilted, the drag direction
  projected into the plane).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from probe.config import ProbeConfig, Target
from probe.friction import GRAVITY_M_S2, ProbeData

#: the benchmark's coefficient pairs (static, kinetic) and per-axis force noise levels (N)
PAIRS = ((0.15, 0.12), (0.4, 0.3), (0.7, 0.55), (1.0, 0.8))
NOISES_N = (0.05, 0.5, 1.5)
FN_N = 10.0
SPEED_M_S = 0.010
DRAG_M = 0.030


@dataclass(frozen=True)
class Case:
    """One generated probe. ``None`` fields are drawn from the seed's generator."""

    mu_s: float = 0.5
    mu_k: float = 0.4
    noise_n: float = 0.5
    seed: int = 0
    sensor: str = "ft"  #: "ft" (flange, tool frame, 1 kHz) or "ur" (built-in, base frame, 500 Hz)
    slope_deg: float | None = None  #: None: 0 or 10 deg by seed
    kt_n_m: float | None = None  #: None: log-uniform 300..3000 N/m (at least mu_s Fn / 20 mm)
    fn_fluct: float | None = None  #: relative amplitude; None: 1..5 %
    fn_fluct_hz: float | None = None  #: None: 1..10 Hz
    ripple: float | None = None  #: None: 0..4 %
    contact_loss_mm: tuple[float, float] | None = None  #: (start, length) of a contact-loss span in drag travel
    slip_at_mm: float | None = None  #: set kt so the breakaway comes at this travel (late breakaway)
    reverse_at_mm: float | None = None  #: the drag reverses here and comes back
    mass_kg: float | None = None  #: tool mass (None: 0.2..1.5 kg)
    post_tare_tilt_deg: float = 0.0  #: the post-tare pose is tilted this much about base x (two-tilt tare check)
    bias_scale: float = 1.0  #: 1: bias +-4 N, drift <= 0.03 N/s
    jitter: bool = True  #: host-stamp jitter (False: a constant 0.5 ms latency)
    gravity_sign: float = 1.0  #: -1: the raw wrench holds the tool's weight with the wrong sign (a convention error)
    #: the probe's settings (the defaults are ProbeConfig's): target normal force, drag speed, each tare's length
    fn_n: float = FN_N
    speed_mm_s: float = SPEED_M_S * 1e3
    tare_s: float = 1.0

    @property
    def rate_hz(self) -> float:
        """The wrench rate: the flange sensor's 1 kHz or the UR built-in sensor's 500 Hz."""
        return 500.0 if self.sensor == "ur" else 1000.0

    @property
    def label(self) -> str:
        return f"{self.mu_s:.2f}/{self.mu_k:.2f} {self.sensor} {self.noise_n:g} N"


@dataclass(frozen=True)
class Generated:
    data: ProbeData
    config: ProbeConfig
    target: Target
    case: Case
    kt_n_m: float
    fn_fluct: float
    fn_fluct_hz: float
    slope_deg: float
    slip_travel_m: float  #: true travel of the first breakaway (NaN if none)
    slip_fn_n: float  #: true normal force at the first breakaway (NaN if none)


def _drag_profile(t: np.ndarray, t0: float, length_m: float, v: float, a: float,
                  reverse_at_m: float | None) -> np.ndarray:
    """Travel along the drag direction at times ``t``: trapezoid(s) of ``length_m`` at ``v``, accel ``a``."""
    def trap(tt: np.ndarray, L: float) -> tuple[np.ndarray, float]:
        ta = v / a
        if L < v * ta:
            ta = math.sqrt(L / a)
        vm = a * ta
        tc = (L - vm * ta) / vm
        T = 2 * ta + tc
        tt = np.clip(tt, 0.0, T)
        s = np.where(tt < ta, 0.5 * a * tt ** 2,
                     np.where(tt < ta + tc, 0.5 * vm * ta + vm * (tt - ta),
                              L - 0.5 * a * np.clip(T - tt, 0, None) ** 2))
        return s, T

    if reverse_at_m is None:
        s, T = trap(t - t0, length_m)
        return s
    s1, T1 = trap(t - t0, reverse_at_m)
    s2, _ = trap(t - t0 - T1 - 0.05, reverse_at_m)
    return s1 - s2


def drag_duration_s(length_m: float = DRAG_M, v: float = SPEED_M_S, a: float = 0.5) -> float:
    return length_m / v + v / a


def generate(case: Case) -> Generated:
    """Raw streams of one probe (see the module docstring), with the config and target to extract them."""
    rng = np.random.default_rng(case.seed)
    u = rng.uniform
    # every draw is made whatever the case overrides, so that an override changes only its own effect
    slope = case.slope_deg if case.slope_deg is not None else (10.0 if case.seed % 2 else 0.0)
    # log-uniform 300..3000 N/m, but stiff enough that the breakaway comes within 20 mm (10 mm of sliding left)
    fn_target = float(case.fn_n)
    v_drag = case.speed_mm_s * 1e-3
    kt_lo = max(300.0, case.mu_s * FN_N / 0.020)  # the tip's range does not depend on the probe's settings
    kt = float(math.exp(u(math.log(kt_lo), math.log(3000.0))))
    kt = case.kt_n_m if case.kt_n_m is not None else kt
    if case.slip_at_mm is not None:
        kt = case.mu_s * fn_target / (case.slip_at_mm * 1e-3)
    fa, ff, rip = u(0.01, 0.05), u(1.0, 10.0), u(0.0, 0.04)
    fa = case.fn_fluct if case.fn_fluct is not None else fa
    ff = case.fn_fluct_hz if case.fn_fluct_hz is not None else ff
    rip = case.ripple if case.ripple is not None else rip
    lam = u(0.5e-3, 3e-3)
    f_tip = u(30.0, 80.0)
    zeta = 0.3
    mass = u(0.2, 1.5)
    mass = case.mass_kg if case.mass_kg is not None else mass
    cog = np.array([u(-0.01, 0.01), u(-0.01, 0.01), u(0.03, 0.08)])
    ph = u(0, 2 * math.pi, 4)
    ur = case.sensor == "ur"
    fs = case.rate_hz

    # ------------------------------------------------------------------ timeline (true seconds)
    t_tare0 = (0.05, 0.05 + case.tare_s)
    t_load = t_tare0[1] + 0.25  # contact 0.25 s after the tare, Fn ramps over 0.3 s
    t_d0 = t_load + 0.6
    drag_T = drag_duration_s(case.reverse_at_mm * 2e-3 if case.reverse_at_mm else DRAG_M, v_drag) + (
        0.05 if case.reverse_at_mm else 0.0)
    t_d1 = t_d0 + drag_T
    t_unload = t_d1 + 0.2
    t_off = t_unload + 0.2
    t_tare1 = (t_off + 0.8, t_off + 0.8 + case.tare_s)
    T = t_tare1[1] + 0.05
    t = np.arange(0.0, T, 1e-3)  # physics on the 1 kHz sample grid
    n = len(t)

    # ------------------------------------------------------------------ geometry
    n_vec = Rotation.from_euler("y", slope, degrees=True).apply([0.0, 0.0, 1.0])
    d = np.array([1.0, 0.0, 0.0])
    t1 = d - (d @ n_vec) * n_vec
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n_vec, t1)
    target = Target((0.4, 0.0, 0.0), tuple(n_vec))
    r_face = Rotation.from_euler("y", slope, degrees=True) * Rotation.from_rotvec([math.pi, 0, 0])
    wob = u(0.3, 1.5)
    wf = u(0.5, 2.0)
    wob_env = np.clip((t - t_load) / 0.3, 0, 1) * np.clip((t_off + 0.3 - t) / 0.3, 0, 1)
    wob_x = np.radians(wob) * wob_env * np.sin(2 * np.pi * wf * t + ph[0])
    wob_y = np.radians(wob) * wob_env * np.sin(2 * np.pi * 0.7 * wf * t + ph[1])
    post_tilt = np.radians(case.post_tare_tilt_deg) * np.clip((t - (t_off + 0.2)) / 0.4, 0, 1)
    r_tool = Rotation.from_rotvec(np.column_stack([post_tilt, np.zeros(n), np.zeros(n)])) * r_face * \
        Rotation.from_rotvec(np.column_stack([wob_x, wob_y, np.zeros(n)]))
    sensor_rv = (Rotation.from_euler("z", u(0, 360), degrees=True) *
                 Rotation.from_euler("x", u(0, 5), degrees=True)).as_rotvec()

    s = _drag_profile(t, t_d0, DRAG_M, v_drag, 0.5,
                      case.reverse_at_mm * 1e-3 if case.reverse_at_mm is not None else None)
    p0 = np.array(target.point_m)
    lateral = 5e-5 * np.sin(2 * np.pi * 0.8 * t + ph[2]) * (s > 0)
    pos = p0 + np.outer(s, t1) + np.outer(lateral, t2) + np.outer(np.where(t < t_load, 0.02, 0.0), n_vec)

    # ------------------------------------------------------------------ normal force
    env = np.clip((t - t_load) / 0.3, 0, 1) * np.clip((t_off - t) / 0.2, 0, 1)
    fluct = 1 + fa * np.sin(2 * np.pi * ff * t + ph[3]) + fa / 3 * np.sin(2 * np.pi * 2.7 * ff * t + ph[2])
    fn = fn_target * env * fluct
    if case.contact_loss_mm is not None:
        a0, L = (v * 1e-3 for v in case.contact_loss_mm)
        edge = 3e-4
        gap = np.clip(np.minimum(s - a0, a0 + L - s) / edge, 0, 1)  # 1 inside the gap
        gap = np.where(t > t_d0, gap, 0.0)
        fn = fn * (1 - gap)
        back = np.flatnonzero((t > t_d0) & (s > a0 + L))
        if len(back):
            tb = t[back[0]]
            fn *= 1 + 0.2 * np.exp(-np.clip(t - tb, 0, None) / 0.05) * (t >= tb)

    # ------------------------------------------------------------------ tangential force (tip spring + Coulomb)
    ft = np.zeros(n)
    y = 0.0
    stuck = True
    f0 = fk0 = 0.0
    t_slip = 0.0
    sgn = 1.0
    slip_travel = slip_fn = math.nan
    w_n = 2 * np.pi * f_tip
    w_d = w_n * math.sqrt(1 - zeta ** 2)
    v = np.gradient(s, t)
    for i in range(n):
        si, fni = s[i], fn[i]
        if fni < 0.05:  # no contact: the spring relaxes, the next touch starts at rest
            y = si
            stuck = True
            ft[i] = 0.0
            continue
        if not stuck and v[i] * sgn <= 0.0:  # the tool stopped or reversed: re-stick where the spring is
            stuck = True
            y = si - ft[i - 1] / kt
        if stuck:
            f = kt * (si - y)
            if abs(f) > case.mu_s * fni:
                stuck = False
                sgn = math.copysign(1.0, f)
                f0 = f
                t_slip = t[i]
                if math.isnan(slip_travel):
                    slip_travel = si
                    slip_fn = fni
                fk0 = sgn * case.mu_k * fni
            else:
                ft[i] = f
                continue
        tau = t[i] - t_slip
        fk = sgn * case.mu_k * fni * (1 + rip * math.sin(2 * math.pi * si / lam + ph[0]))
        f = fk + (f0 - fk0) * math.exp(-zeta * w_n * tau) * math.cos(w_d * tau)
        if f * sgn < 0:
            f = 0.0
        ft[i] = f
        y = si - f / kt

    # force ON the tool, base frame: the surface pushes along +n, friction opposes the motion (-t1)
    f_contact = np.outer(fn, n_vec) - np.outer(ft, t1)

    # ------------------------------------------------------------------ sensor
    bias = np.concatenate([u(-4, 4, 3), u(-0.2, 0.2, 3)]) * case.bias_scale
    drift = np.concatenate([u(-0.03, 0.03, 3), u(-0.002, 0.002, 3)]) * case.bias_scale
    g_base = np.array([0.0, 0.0, -mass * GRAVITY_M_S2]) * case.gravity_sign
    noise = 1.5 if ur else case.noise_n
    if ur:
        f_meas = f_contact + g_base
        tq = np.zeros((n, 3))
    else:
        r_sensor = (r_tool * Rotation.from_rotvec(sensor_rv)).as_matrix()
        f_meas = np.einsum("nji,nj->ni", r_sensor, f_contact + g_base)  # R^T f: base -> sensor axes
        g_s = np.einsum("nji,j->ni", r_sensor, g_base)
        tq = np.cross(cog, g_s)
    w = np.hstack([f_meas, tq]) + bias + np.outer(t, drift)
    w[:, :3] += noise * rng.standard_normal((n, 3))
    w[:, 3:] += 0.02 * noise * rng.standard_normal((n, 3))
    keep = np.arange(0, n, 2) if ur else np.arange(n)
    ts, w = t[keep], w[keep]

    # ------------------------------------------------------------------ host stamps
    def stamps(tt: np.ndarray, lat_ms: float) -> np.ndarray:
        if not case.jitter:
            return np.round((tt + 5e-4) * 1e9).astype(np.int64)
        lat = 0.2e-3 + rng.exponential(lat_ms * 1e-3, len(tt))
        stall = rng.random(len(tt)) < 0.01
        lat[stall] += rng.uniform(2e-3, 4e-3, int(stall.sum()))
        return np.maximum.accumulate(np.round((tt + lat) * 1e9).astype(np.int64))

    w_ns = stamps(ts, 0.3)
    pk = np.arange(0, n, 2)  # 500 Hz arm states
    p_ns = stamps(t[pk], 0.4)
    quat = r_tool[pk].as_quat()
    S = 1e9
    data = ProbeData(
        wrench_ns=w_ns, wrench=w, wrench_status=np.zeros(len(w_ns), np.uint32), pose_ns=p_ns,
        position_m=pos[pk], orientation_xyzw=quat,
        tare_windows_ns=((int(t_tare0[0] * S), int(t_tare0[1] * S)), (int(t_tare1[0] * S), int(t_tare1[1] * S))),
        drag_window_ns=(int((t_d0 - 0.005) * S), int((t_d1 + 0.02) * S)), window_ns=(0, int(T * S)))
    over = {"tool.mass_kg": mass, "tool.cog_m": list(cog), "tool.sensor_rotvec_rad": list(sensor_rv)}
    if ur:
        over = {"tool.sensor_frame": "base", "tool.mass_kg": mass}
    over.update({"load.target_force_n": fn_target, "drag.speed_mm_s": case.speed_mm_s, "tare.duration_s": case.tare_s})
    cfg = ProbeConfig().with_overrides(over)
    return Generated(data, cfg, target, case, kt, fa, ff, slope, slip_travel, slip_fn)


def sweep_cases(seeds: int) -> list[tuple[str, list[Case]]]:
    """The benchmark's rows: each pair at each noise level (flange sensor) and on the UR built-in sensor."""
    rows = []
    for k, (ms, mk) in enumerate(PAIRS):
        for j, nz in enumerate(NOISES_N):
            rows.append((f"{ms:.2f} {mk:.2f} ft {nz:4.2f}",
                         [Case(ms, mk, nz, seed=10_000 * k + 100 * j + s) for s in range(seeds)]))
        rows.append((f"{ms:.2f} {mk:.2f} ur 1.50",
                     [Case(ms, mk, 1.5, seed=10_000 * k + 900 + s, sensor="ur") for s in range(seeds)]))
    return rows


def adversarial_cases(seeds: int) -> list[tuple[str, str, list[Case]]]:
    """(name, the flag expected, cases): contact losses, late breakaway, reversal, no breakaway."""
    out: list[tuple[str, str, list[Case]]] = []
    pairs = PAIRS
    for L in (1.0, 5.0, 10.0, 15.0):
        cs = []
        for s in range(seeds):
            ms, mk = pairs[s % len(pairs)]
            start = 6.0 + (s * 3.7) % max(1.0, 22.0 - L)
            cs.append(Case(ms, mk, NOISES_N[s % 3], seed=50_000 + int(L) * 100 + s, contact_loss_mm=(start, L)))
        out.append((f"contact loss {L:g} mm", "CONTACT_LOST", cs))
    # Fn fluctuating by 1 % only, so that the slip lands at 28 +- 0.4 mm (2 mm of sliding at most)
    out.append(("late breakaway (28 mm)", "NO_SLIP",
                [Case(1.0, 0.8, NOISES_N[s % 3], seed=60_000 + s, slip_at_mm=28.0, fn_fluct=0.01)
                 for s in range(seeds)]))
    out.append(("reversed half-way", "DIRECTION_INCONSISTENT",
                [Case(0.5, 0.4, NOISES_N[s % 3], seed=61_000 + s, reverse_at_mm=15.0) for s in range(seeds)]))
    out.append(("no breakaway", "NO_SLIP",
                [Case(0.9, 0.7, NOISES_N[s % 3], seed=62_000 + s, kt_n_m=250.0) for s in range(seeds)]))
    return out


def with_seed(case: Case, seed: int) -> Case:
    return replace(case, seed=seed)
