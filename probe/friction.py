"""Friction extraction: a pure function from the logged streams to a :class:`FrictionResult`.

:func:`extract_friction` takes exactly what the session log holds -- wrench
samples (host ns as int64, raw sensor-frame wrench as float64), arm poses (host
ns, position, orientation quaternion ``(x, y, z, w)`` as logged in
``geometry_msgs/PoseStamped``), the tare and drag windows (host ns, from the
probe's events) and the probe config -- and nothing else, so the live routine
and ``feelit replay`` compute the same result bit for bit.

Conventions of the input (docs/probe.md, "Conventions"): the raw wrench is the force and torque
ON the tool, measured in the sensor frame, the tool's own weight included and no bias removed
(pressing into a surface gives a positive ``f . n`` after the rotation to the base frame). With
``tool.sensor_frame = "tool"`` the sensor axes in the base frame are ``R_base_tool(t) @
R(tool.sensor_rotvec_rad)``: the rotation vector maps sensor axes into the TCP frame. With
``"base"`` (the UR's built-in TCP sensor) the wrench is already in base axes. ``wrench_status``
holds one status per wrench sample.

Method (frames: base; ``n`` the surface normal, ``t1`` the drag direction in the surface plane as the
tool actually moved -- towards its farthest point in the drag --, ``t2 = n x t1``):

1. Time alignment: tool positions are linearly interpolated and orientations
   spherically interpolated (slerp, shortest arc) at each wrench stamp.
2. Compensation: the bias is the mean raw wrench over each tare window (minus
   the tool's gravity there); with a second (post-probe) tare window the bias
   is interpolated linearly in time between the two windows, which removes a
   linear sensor drift. Tool gravity ``m g`` is recomputed in the sensor frame
   for every sample, so a sensor that rotates after the tare stays compensated.
   Two tare biases more than ``max_tare_change_n`` apart raise ``TARE_INCONSISTENT``
   (fast drift; or, with the tares at different orientations, a wrong tool mass or
   gravity sign). The variance of the bias (per-axis noise variance / samples, interpolated)
   enters both coefficients' sd.
3. Surface frame: ``Fn = f . n`` (pressing = positive), ``Ft`` the tangential
   magnitude, and the signed friction force ``-f . t1`` (friction opposes the drag).
4. Filtering: Butterworth (``scipy.signal.butter``, second-order sections),
   zero-phase ``sosfiltfilt`` for the result, causal ``sosfilt`` (started at
   the first value) for the live display. ``mu(t) = Ft / Fn`` where the filtered
   ``Fn`` is at least half the target force, NaN elsewhere. Inside the drag window a
   span of more than ``contact_loss_min_s`` below half the target raises ``CONTACT_LOST``
   (its travel span in the reason); below half the target for half the drag is ``NO_CONTACT``.
   A drag that comes back more than ``reversal_mm`` is ``DIRECTION_INCONSISTENT`` and only
   its outward part is used.
5. Slip onset, fitted on the raw friction FORCE of the longest contact run against the
   tool's drag travel ``x`` (not on the ratio, which is no straight line when Fn moves):
   a stick line ``Ft = a + b x`` (the tip's tangential compliance loads linearly with
   travel, whatever Fn does), then sliding ``Ft = c Fn_f(t)`` (Coulomb: proportional to
   the filtered normal force). When that run starts the drag, the stick line also takes the
   rest under load just before it (``load.settle_s``, the routine's settle at the target
   force, at zero travel): the contact is stuck there and the tangential force is continuous
   when the tool starts, so those samples pin the line's intercept (a short ramp of a stiff
   tip has few samples of its own). The least-squares change point over every break that
   leaves at least ``_MIN_SLIDE_SAMPLES`` (so a late breakaway is found where it is, not
   3 mm early), constrained to a rising ramp and a force that drops at breakaway. A
   breakaway rings down over a few ms (the tip's resonance), so the step model counts
   a few samples past the peak as stick; a hinge fit (stick line, then a free straight
   descent over ``_HINGE_SAMPLES``) moves the onset back to the peak. Sliding that
   keeps rising like the ramp, or no drop at all, is "no breakaway"; a drop too close
   to the end of the drag (less than ``min_slide_mm`` of sliding) is a late breakaway;
   both ``NO_SLIP``.
6. Static coefficient: the stick line at the onset (the peak force) divided by Fn at the
   onset. Fn there is denoised in the transform domain over the same run (:func:`_fn_at_slip`:
   the DCT coefficients above ``_FN_DCT_THRESHOLD`` noise sd are the force controller's
   fluctuation at whatever frequencies it has; a fixed low-pass either passes the noise or
   cuts a 10 Hz fluctuation). Its sd combines, in quadrature: the line's
   regression sd at the onset (inflated by the lag-1 autocorrelation of the residuals for
   ripple or misfit), the spread of the peak over the candidate breaks weighted by their
   likelihood (a small drop in much noise leaves the break uncertain), 1.5 samples of
   slip-point resolution, Fn's estimated error, and the tare bias error on Ft and Fn.
   Assumptions: the stick ramp is straight in travel from the rest to the peak (a Mindlin-like
   rounding before gross slip would bias the peak low by the rounding); the tool moves
   steadily through the breakaway; the normal force is smooth (its fluctuation is a few
   strong spectral lines or a slow trend, not broadband noise of its own).
   Kinetic coefficient: over steady sliding (drag travel beyond ``kinetic_start_mm`` and
   ``onset_settle_mm`` past the onset, tool moving, not within a re-loading stretch of one
   stick-ramp length after a contact loss), the Huber M-estimate of ``mu`` in ``Ft = mu Fn``
   on the raw forces (:func:`_kinetic_level`; for Gaussian noise the ratio of sums, 95 %
   efficient, where the median of the ratio is 64 %; spikes count linearly, not squared);
   ``mu_kinetic_sd`` is the spread of the filtered ratio (1.4826 MAD), ``mu_kinetic_se`` the
   estimate's standard error: the linearised variance from 2 mm batches of travel (ripple
   and Fn coupling are correlated, which a white-noise formula misses) plus the tare bias
   error.
7. Quality flags (:class:`QualityFlag`, each with a human-readable reason); any
   raised flag withholds the measurement unless ``force=True``.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.fft import dct
from scipy.ndimage import binary_dilation
from scipy.signal import butter, sosfilt, sosfilt_zi, sosfiltfilt
from scipy.spatial.transform import Rotation

from .config import ProbeConfig, Target

__all__ = ["QualityFlag", "Phase", "FrictionResult", "ProbeData", "extract_friction", "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.80665
_SATURATION_BITS = 0x7F  # drivers.types.WrenchStatus overload bits and SATURATED
_LOADED_FRACTION = 0.5  #: mu is computed, and contact counts as held, where filtered Fn >= this x the target
_ONSET_RESOLUTION = 1.5  #: sd of the located slip sample (samples): the peak falls between samples, the ring-down blurs it
_HINGE_SAMPLES = 8  #: the breakaway's ring-down is modelled as a straight descent over this many samples
_MIN_SLIDE_SAMPLES = 10  #: the change-point search leaves at least this many samples of sliding
_FN_DCT_THRESHOLD = 5.0  #: Fn at the slip point: DCT coefficients above this many noise sd are signal
_FN_DCT_NEIGHBOURS = 4  #: ... and so are those within this many of one, above _FN_DCT_LOW noise sd
_FN_DCT_LOW = 2.5
#: the plug-in sd of the thresholded estimate misses the variance of keeping or dropping the
#: coefficients near the threshold; on bench/bench_friction.py the rms of the Fn error over the
#: plug-in sd is 0.8-2.6 per row (median 1.6); x 1.5 gives a static coverage of 0.71 / 0.95 overall
#: and an rms error/sd of 0.67-1.34 per row (docs/readme/friction2.md)
_FN_SD_FACTOR = 1.5
_KINETIC_BLOCK_M = 2e-3  #: batch length (travel) of the kinetic standard error
_HUBER_K = 1.345  #: Huber's tuning constant: 95 % efficiency for Gaussian noise


class QualityFlag(enum.IntFlag):
    """Why a probe's result should not be trusted (bits of ``ProbeResult.quality_flags``)."""

    OK = 0
    NO_CONTACT = 1 << 0
    FN_UNSTABLE = 1 << 1
    NO_SLIP = 1 << 2
    SATURATED = 1 << 3
    TOO_FEW_SAMPLES = 1 << 4
    DIRECTION_INCONSISTENT = 1 << 5
    CONTACT_LOST = 1 << 6  #: the normal force dropped out for a span inside the drag
    TARE_INCONSISTENT = 1 << 7  #: the two tare windows disagree (drift, or a wrong gravity convention)


class Phase(enum.IntEnum):
    """Per-sample phase code in :attr:`FrictionResult.phase`."""

    OUTSIDE = 0  #: not in the drag window or not loaded
    STICK = 1
    SLIP_ONSET = 2
    SLIDING = 3
    STEADY = 4  #: steady sliding: the kinetic window


@dataclass(frozen=True, eq=False)
class FrictionResult:
    """One probe's friction estimate. Coefficients are dimensionless, forces N, travel m.

    Arrays are per wrench sample (``t_ns``). Compare two results with :meth:`equals`
    (bitwise, NaN == NaN).
    """

    mu_static: float
    mu_static_sd: float
    mu_kinetic: float
    mu_kinetic_sd: float  #: robust sd (spread) of mu over steady sliding
    mu_kinetic_se: float  #: standard error of the kinetic estimate
    n_stick: int
    n_kinetic: int
    n_samples: int
    normal_force_n: float  #: mean filtered Fn over the drag
    normal_force_cv: float
    slide_speed_m_s: float  #: median tool speed over steady sliding
    slip_onset_ns: int  #: -1 if none
    slip_onset_travel_m: float
    sample_rate_hz: float
    flags: QualityFlag
    reasons: tuple[str, ...]
    measurement_kind: str
    measurement: float | None
    measurement_sd: float
    contact_point_m: tuple[float, float, float]
    t_ns: np.ndarray = field(repr=False)
    fn_n: np.ndarray = field(repr=False)
    ft_n: np.ndarray = field(repr=False)
    mu: np.ndarray = field(repr=False)
    mu_causal: np.ndarray = field(repr=False)
    travel_m: np.ndarray = field(repr=False)
    speed_m_s: np.ndarray = field(repr=False)
    phase: np.ndarray = field(repr=False)

    @property
    def ok(self) -> bool:
        return self.flags == QualityFlag.OK

    _ARRAYS = ("t_ns", "fn_n", "ft_n", "mu", "mu_causal", "travel_m", "speed_m_s", "phase")

    def scalars(self) -> dict[str, object]:
        """Every non-array field (for reports, comparisons and the log)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in self._ARRAYS}

    def equals(self, other: "FrictionResult") -> bool:
        """Bitwise equality of every field (NaN equal to NaN)."""
        for k, v in self.scalars().items():
            w = getattr(other, k)
            if isinstance(v, float) and isinstance(w, float):
                if not (v == w or (math.isnan(v) and math.isnan(w))):
                    return False
            elif v != w:
                return False
        return all(np.array_equal(getattr(self, k), getattr(other, k), equal_nan=getattr(self, k).dtype.kind == "f")
                   for k in self._ARRAYS)


def _design(config: ProbeConfig, fs: float) -> np.ndarray:
    fc = config.filter.cutoff_hz
    if not fc < 0.5 * fs:
        raise ValueError(f"filter cutoff {fc} Hz is not below the Nyquist frequency {0.5 * fs:.1f} Hz")
    return butter(config.filter.order, fc, btype="low", fs=fs, output="sos")


def _empty_result(config: ProbeConfig, t_ns: np.ndarray, flags: QualityFlag, reasons: list[str],
                  fs: float = float("nan")) -> FrictionResult:
    n = len(t_ns)
    nan = np.full(n, np.nan)
    return FrictionResult(
        mu_static=math.nan, mu_static_sd=math.nan, mu_kinetic=math.nan, mu_kinetic_sd=math.nan,
        mu_kinetic_se=math.nan, n_stick=0, n_kinetic=0, n_samples=n, normal_force_n=math.nan,
        normal_force_cv=math.nan, slide_speed_m_s=math.nan, slip_onset_ns=-1, slip_onset_travel_m=math.nan,
        sample_rate_hz=fs, flags=flags, reasons=tuple(reasons), measurement_kind=config.extraction.measurement,
        measurement=None, measurement_sd=math.nan, contact_point_m=(math.nan,) * 3,  # type: ignore[arg-type]
        t_ns=np.asarray(t_ns, np.int64), fn_n=nan, ft_n=nan.copy(), mu=nan.copy(), mu_causal=nan.copy(),
        travel_m=nan.copy(), speed_m_s=nan.copy(), phase=np.zeros(n, np.int8))


def _slerp(tp: np.ndarray, q: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions ``q`` (x, y, z, w) at stamps ``tp`` to ``tq``
    (``tq`` within ``[tp[0], tp[-1]]``); vectorised (scipy's Slerp costs ~10 ms per 10k samples here)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    i = np.clip(np.searchsorted(tp, tq, side="right") - 1, 0, len(tp) - 2)
    t0, t1 = tp[i], tp[i + 1]
    u = ((tq - t0) / (t1 - t0).astype(np.float64))[:, None]
    q0, q1 = q[i], q[i + 1]
    d = np.sum(q0 * q1, axis=1)
    q1 = np.where(d[:, None] < 0, -q1, q1)  # shortest arc: q and -q are the same rotation
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))[:, None]
    small = theta[:, 0] < 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.sin(theta)
        w0 = np.where(small[:, None], 1.0 - u, np.sin((1.0 - u) * theta) / s)
        w1 = np.where(small[:, None], u, np.sin(u * theta) / s)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _window_mask(t: np.ndarray, w: tuple[int, int]) -> np.ndarray:
    return (t >= int(w[0])) & (t <= int(w[1]))


@dataclass(frozen=True, eq=False)
class ProbeData:
    """One probe's raw streams, exactly as the routine received and logged them.

    Times are host monotonic nanoseconds (int64; the session log's log time of each
    sample). ``wrench`` is ``(N, 6)`` float64 ``fx, fy, fz, tx, ty, tz`` (N, Nm): the raw
    force and torque ON the tool measured in the sensor frame, the tool's own weight
    included, no bias removed. ``wrench_status`` holds the ``drivers.types.WrenchStatus``
    bits of every wrench sample (``(N,)`` uint32, aligned with ``wrench``; 0 = OK). Poses are
    the TCP in the base frame: ``position_m`` ``(M, 3)`` and ``orientation_xyzw`` ``(M, 4)``
    (unit quaternions, as logged in ``geometry_msgs/PoseStamped``). ``tare_windows_ns``: one
    or two ``(start, end)`` windows (inclusive) at rest out of contact, the first before
    contact; a second one after the retract enables drift compensation. ``drag_window_ns``:
    ``(start, end)`` of the drag (the routine's ``slide`` phase). ``window_ns``: the probe's
    whole window (``(0, 0)`` when unknown); ``wrench_seq`` / ``arm_seq``: the drivers' sequence
    numbers of the first and last sample of each stream (what the probe record logs, so that
    replay selects exactly these samples), ``None`` when unknown.
    """

    wrench_ns: np.ndarray
    wrench: np.ndarray
    wrench_status: np.ndarray
    pose_ns: np.ndarray
    position_m: np.ndarray
    orientation_xyzw: np.ndarray
    tare_windows_ns: tuple[tuple[int, int], ...]
    drag_window_ns: tuple[int, int]
    window_ns: tuple[int, int] = (0, 0)
    wrench_seq: tuple[int, int] | None = None
    arm_seq: tuple[int, int] | None = None


def extract_friction(data: ProbeData, config: ProbeConfig, target: Target, *, force: bool = False) -> FrictionResult:
    """Friction coefficients of one probe from its raw streams (see the module docstring).

    ``data``: the probe's :class:`ProbeData`; ``config``, ``target``: the probe's config and
    target (normal, expected surface); ``force``: hand out the measurement even when a quality
    flag is raised. ValueError for arrays of inconsistent shapes.
    """
    t = np.asarray(data.wrench_ns)
    if t.dtype != np.int64:
        t = t.astype(np.int64)
    w_raw = np.asarray(data.wrench, dtype=np.float64)
    tp = np.asarray(data.pose_ns).astype(np.int64, copy=False)
    pos = np.asarray(data.position_m, dtype=np.float64)
    quat = np.asarray(data.orientation_xyzw, dtype=np.float64)
    wrench_status = np.asarray(data.wrench_status)
    tare_windows_ns = data.tare_windows_ns
    drag_window_ns = data.drag_window_ns
    if w_raw.ndim != 2 or w_raw.shape[1] != 6 or len(t) != len(w_raw):
        raise ValueError(f"wrench must be (N, 6) with N stamps, got {w_raw.shape} and {t.shape}")
    if wrench_status.shape != t.shape:
        raise ValueError(f"wrench_status must hold one status per wrench sample, got {wrench_status.shape} for "
                         f"{t.shape}")
    if pos.shape != (len(tp), 3) or quat.shape != (len(tp), 4):
        raise ValueError(f"poses must be (M, 3) and (M, 4) with M stamps, got {pos.shape}, {quat.shape}, {tp.shape}")
    if not 1 <= len(tare_windows_ns) <= 2:
        raise ValueError(f"need one or two tare windows, got {len(tare_windows_ns)}")
    ex = config.extraction
    flags = QualityFlag.OK
    reasons: list[str] = []

    def flag(f: QualityFlag, why: str) -> None:
        nonlocal flags
        flags |= f
        reasons.append(f"{f.name.lower()}: {why}")

    order = np.argsort(t, kind="stable")
    if np.any(order != np.arange(len(t))):
        t, w_raw = t[order], w_raw[order]
        wrench_status = wrench_status[order]
    porder = np.argsort(tp, kind="stable")
    tp, pos, quat = tp[porder], pos[porder], quat[porder]
    keep = np.concatenate([[True], np.diff(tp) > 0]) if len(tp) else np.zeros(0, bool)
    tp, pos, quat = tp[keep], pos[keep], quat[keep]

    min_n = 3 * (2 * ((config.filter.order + 1) // 2) + 1) + 1  # sosfiltfilt's default pad length + 1
    if len(t) < max(min_n, ex.min_stick_samples) or len(tp) < 2:
        flag(QualityFlag.TOO_FEW_SAMPLES, f"{len(t)} wrench samples and {len(tp)} poses")
        return _empty_result(config, t, flags, reasons)
    dt = np.diff(t)
    fs = 1e9 / float(np.median(dt)) if len(dt) else float("nan")

    # ---------------------------------------------------------------- 1. alignment
    tq = np.clip(t, tp[0], tp[-1])
    p_at = np.column_stack([np.interp(tq, tp, pos[:, k]) for k in range(3)])
    tool = config.tool
    if tool.sensor_frame == "tool":
        # sensor axes in base = R_tool(t) @ R_sensor_in_tcp
        if np.all(quat == quat[0]):  # the usual probe: one orientation throughout (no interpolation needed)
            r_tool = np.broadcast_to(Rotation.from_quat(quat[0]).as_matrix(), (len(t), 3, 3))
        else:
            r_tool = Rotation.from_quat(_slerp(tp, quat, tq)).as_matrix()
        if any(tool.sensor_rotvec_rad):
            r_sensor = r_tool @ Rotation.from_rotvec(tool.sensor_rotvec_rad).as_matrix()
        else:
            r_sensor = r_tool
    else:
        r_sensor = np.broadcast_to(np.eye(3), (len(t), 3, 3))

    # ---------------------------------------------------------------- 2. compensation
    if tool.mass_kg > 0:
        # R^T g: the base-frame gravity in the sensor frame
        g_s = r_sensor[:, 2, :] * (-tool.mass_kg * GRAVITY_M_S2)
        grav = np.hstack([g_s, np.cross(np.array(tool.cog_m), g_s)])
    else:
        grav = np.zeros((len(t), 6))
    w_g = w_raw - grav
    biases, centres, bias_vars, noise_vars = [], [], [], []
    for k, win in enumerate(tare_windows_ns):
        m = _window_mask(t, win)
        if not m.any():
            flag(QualityFlag.TOO_FEW_SAMPLES, f"tare window {k} has no wrench samples")
            continue
        biases.append(w_g[m].mean(axis=0))
        centres.append(float(t[m].mean()))
        nv = float(w_g[m][:, :3].var(axis=0).mean()) if m.sum() > 1 else 0.0
        noise_vars.append(nv)
        bias_vars.append(nv / float(m.sum()))  # variance of the mean, per force axis
    if not biases:
        return _empty_result(config, t, flags, reasons, fs)
    if len(biases) == 2 and centres[1] > centres[0]:
        b0, b1 = biases
        frac = np.clip((t - centres[0]) / (centres[1] - centres[0]), 0.0, 1.0)
        bias = b0 + frac[:, None] * (b1 - b0)
        bias_var = (1.0 - frac) ** 2 * bias_vars[0] + frac ** 2 * bias_vars[1]
        change = float(np.linalg.norm(b1[:3] - b0[:3]))
        if change > ex.max_tare_change_n:
            flag(QualityFlag.TARE_INCONSISTENT,
                 f"the two tare windows' force biases differ by {change:.2f} N (limit {ex.max_tare_change_n:g} N): "
                 "a sensor drifting fast, or a tool mass, centre of mass or gravity sign that does not match "
                 "the sensor (docs/probe.md, conventions)")
    else:
        bias = np.broadcast_to(biases[0], w_g.shape)
        bias_var = np.full(len(t), bias_vars[0])
    w_c = w_g - bias
    noise_sd = math.sqrt(float(np.mean(noise_vars)))  # per force axis, N

    # ---------------------------------------------------------------- 3. surface frame
    fc = w_c[:, :3]
    f_base = (r_sensor[:, :, 0] * fc[:, 0:1] + r_sensor[:, :, 1] * fc[:, 1:2]) + r_sensor[:, :, 2] * fc[:, 2:3]
    n_vec, t1_cmd, _ = config.frame(target)
    in_drag = _window_mask(t, drag_window_ns)
    if not in_drag.any():
        flag(QualityFlag.NO_CONTACT, "no wrench samples in the drag window")
        return _empty_result(config, t, flags, reasons, fs)
    dr_idx = np.flatnonzero(in_drag)
    i_first = int(dr_idx[0])
    # the drag direction as the tool moved: towards its farthest point (a reversed drag has one too)
    excursion = p_at[dr_idx] - p_at[i_first]
    excursion -= np.outer(excursion @ n_vec, n_vec)
    far = int(np.argmax(np.einsum("ij,ij->i", excursion, excursion)))
    move = excursion[far]
    move_len = float(np.linalg.norm(move))
    t1 = move / move_len if move_len > 1e-4 else t1_cmd
    t2 = np.cross(n_vec, t1)
    fn = f_base @ n_vec
    ft1 = f_base @ t1
    ft2 = f_base @ t2

    # ---------------------------------------------------------------- 4. filtering
    sos = _design(config, fs)
    x = np.vstack([fn, ft1, ft2])
    y = sosfiltfilt(sos, x, axis=-1)
    zi = sosfilt_zi(sos)[:, None, :] * x[:, 0][None, :, None]
    yc, _ = sosfilt(sos, x, axis=-1, zi=zi)
    fn_f, ft1_f, ft2_f = y
    ft_f = np.hypot(ft1_f, ft2_f)
    half = _LOADED_FRACTION * config.load.target_force_n
    loaded = fn_f >= half
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = np.where(loaded, ft_f / fn_f, np.nan)
        mu_c = np.where(yc[0] >= half, np.hypot(yc[1], yc[2]) / yc[0], np.nan)

    # saturation anywhere in the probe spoils either the bias or the forces
    sat = np.abs(w_raw[:, :3]).max(axis=1) >= ex.saturation_force_n
    sat |= (wrench_status.astype(np.int64) & _SATURATION_BITS) != 0
    if sat.any():
        flag(QualityFlag.SATURATED, f"{int(sat.sum())} samples at the sensor's range or flagged overloaded")

    # ---------------------------------------------------------------- kinematics
    travel = (p_at - p_at[i_first]) @ t1
    s_pose = (pos - p_at[i_first]) @ t1
    v_pose = np.gradient(s_pose, tp.astype(np.float64) * 1e-9) if len(tp) > 1 else np.zeros(len(tp))
    speed = np.interp(tq, tp, v_pose)
    phase = np.zeros(len(t), np.int8)
    contact_point = tuple(float(v) for v in p_at[i_first])
    base = dict(n_samples=len(t), sample_rate_hz=fs, measurement_kind=ex.measurement, t_ns=t, fn_n=fn_f, ft_n=ft_f,
                mu=mu, mu_causal=mu_c, travel_m=travel, speed_m_s=speed, contact_point_m=contact_point)

    # reversal: the extraction uses the drag up to the farthest point only
    x_drag = travel[dr_idx]
    k_far = int(np.argmax(x_drag))
    back_m = float(x_drag[k_far] - x_drag[k_far:].min())
    forward = np.ones(len(t), bool)
    if back_m > ex.reversal_mm * 1e-3:
        forward[dr_idx[k_far + 1:]] = False
        flag(QualityFlag.DIRECTION_INCONSISTENT, f"the drag reversed: {x_drag[k_far] * 1e3:.1f} mm along the drag "
             f"direction, then {back_m * 1e3:.1f} mm back (limit {ex.reversal_mm:g} mm)")

    n_drag = len(dr_idx)
    n_loaded = int(loaded[dr_idx].sum())
    if n_loaded < 0.5 * n_drag or n_loaded < ex.min_stick_samples:
        why = (f"normal force below {_LOADED_FRACTION:g} x the target ({half:g} N) for {n_drag - n_loaded} of "
               f"{n_drag} drag samples")
        fn_med = float(np.median(fn_f[dr_idx]))
        if fn_med < -half:
            why += (f"; it is {fn_med:.1f} N, pulling: the wrench must be the force ON the tool "
                    "(docs/probe.md, conventions)")
        flag(QualityFlag.NO_CONTACT, why)
        return FrictionResult(mu_static=math.nan, mu_static_sd=math.nan, mu_kinetic=math.nan, mu_kinetic_sd=math.nan,
                              mu_kinetic_se=math.nan, n_stick=0, n_kinetic=0, normal_force_n=math.nan,
                              normal_force_cv=math.nan, slide_speed_m_s=math.nan, slip_onset_ns=-1,
                              slip_onset_travel_m=math.nan, flags=flags, reasons=tuple(reasons), measurement=None,
                              measurement_sd=math.nan, phase=phase, **base)  # type: ignore[arg-type]

    # contact loss: runs of unloaded samples inside the drag (before the reversal point)
    runs = _runs(~loaded[dr_idx] & forward[dr_idx])
    lost = [(int(dr_idx[a]), int(dr_idx[b - 1])) for a, b in runs
            if (t[dr_idx[b - 1]] - t[dr_idx[a]]) * 1e-9 >= ex.contact_loss_min_s]
    if lost:
        spans = ", ".join(f"{travel[a] * 1e3:.1f}..{travel[b] * 1e3:.1f} mm" for a, b in lost)
        flag(QualityFlag.CONTACT_LOST, f"normal force below {_LOADED_FRACTION:g} x the target ({half:g} N) over "
             f"{spans} of the drag (spans longer than {ex.contact_loss_min_s * 1e3:g} ms)")

    win = in_drag & loaded & forward
    win_idx = np.flatnonzero(win)
    fn_mean = float(fn_f[win_idx].mean())
    fn_cv = float(fn_f[win_idx].std() / fn_mean)
    if fn_cv > ex.max_fn_cv:
        flag(QualityFlag.FN_UNSTABLE, f"normal force coefficient of variation {fn_cv:.2f} above {ex.max_fn_cv:.2f}")

    # ---------------------------------------------------------------- 5. change point: stick ramp | sliding level
    # fitted on the longest contact run (between contact losses) in travel
    wruns = _runs(win[dr_idx])
    a0, a1 = max(wruns, key=lambda r: x_drag[r[1] - 1] - x_drag[r[0]])
    idx = dr_idx[a0:a1]
    n_pre = 0
    rest_n = int(round(config.load.settle_s * fs))
    if a0 == 0 and rest_n > 0:
        # the rest under load before the drag: the contact is stuck at zero travel, so these samples
        # pin the stick line's intercept (the tangential force is continuous when the tool starts)
        i0 = int(idx[0])
        pre = np.arange(max(0, i0 - rest_n), i0)
        pre = pre[::-1][np.cumprod(loaded[pre[::-1]]).astype(bool)][::-1]
        n_pre = len(pre)
        idx = np.concatenate([pre, idx])
    xs = travel[idx]
    fts = -ft1[idx]  # raw friction force, N (friction opposes the drag)
    fnw = fn_f[idx]
    n = len(idx)
    step = max(float(np.median(np.abs(np.diff(xs)))) if n > 1 else 0.0, 1e-9)
    lo = max(ex.min_stick_samples, 3) + n_pre
    hi = n - _MIN_SLIDE_SAMPLES
    onset_k = -1
    f_peak = sd_line = b = b_r = drop = sigma_l = math.nan
    var_loc = 0.0
    no_peak = True
    if hi > lo:
        xc = xs - xs.mean()
        z = np.zeros(1)
        cs = [np.concatenate([z, np.cumsum(v)]) for v in
              (np.ones(n), xc, fts, xc * xc, xc * fts, fts * fts, fts * fnw, fnw * fnw)]
        j = np.arange(lo, hi + 1)

        def line_fit(i0: np.ndarray | int, i1: np.ndarray | int):
            N, Sx, Sy, Sxx, Sxy, Syy = (c[i1] - c[i0] for c in cs[:6])
            vxx = Sxx - Sx * Sx / N
            vxy = Sxy - Sx * Sy / N
            vyy = Syy - Sy * Sy / N
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = np.where(vxx > 0, vxy / vxx, 0.0)
            return vyy - slope * vxy, slope, N, Sx / N, Sy / N, vxx

        sse_l, slope_l, n_l, mx_l, my_l, vxx_l = line_fit(0, j)
        # sliding: friction proportional to the normal force, Ft = c Fn, over everything after the break
        s_ff = cs[5][n] - cs[5][j]
        s_fn = cs[6][n] - cs[6][j]
        s_nn = cs[7][n] - cs[7][j]
        level = s_fn / s_nn
        cost = sse_l + (s_ff - s_fn * level)
        # physics: the stick ramp rises and the force drops (never rises) at breakaway
        end_l = my_l + slope_l * (xc[j - 1] - mx_l)
        drops = end_l - level * fnw[j - 1]
        feasible = (slope_l > 0) & (drops >= 0)
        if feasible.any():
            no_peak = False
            k = int(np.argmin(np.where(feasible, cost, np.inf)))
            onset_k = int(j[k]) - 1  # last stick sample
            drop = float(drops[k])
            b_r = float(line_fit(int(j[k]), n)[1])  # trend of the sliding part, for the no-breakaway check
            sigma_l = math.sqrt(max(float(sse_l[k]), 0.0) / max(float(n_l[k]) - 2, 1.0))
            # a breakaway rings down over a few ms: samples just past the peak still lie near the
            # ramp and the step model counts them as stick; a local hinge fit finds the peak
            # where the break is uncertain (a small drop in much noise), so is the peak: the spread of the
            # ramp's end over the candidate breaks, weighted by their likelihood exp(-d cost / 2 s^2)
            masked = np.where(feasible, cost, np.inf)
            s2 = max(float(masked[k]), 1e-300) / max(n - 4, 1)
            wts = np.exp(-(masked - masked[k]) / (2.0 * s2))
            var_loc = float(np.sum(wts * (end_l - end_l[k]) ** 2) / np.sum(wts))
            onset_k, var_hinge = _refine_onset(xc, fts, onset_k, lo, float(my_l[k] - slope_l[k] * mx_l[k]),
                                               float(slope_l[k]), sigma_l)
            var_loc += var_hinge
            sse, slope, nk, mx, my, vxx = (float(v) for v in line_fit(0, onset_k + 1))
            if vxx > 0 and nk > 2:
                b = slope
                sigma_l = math.sqrt(max(sse, 0.0) / (nk - 2))
                r = fts[: onset_k + 1] - (my + b * (xc[: onset_k + 1] - mx))
                rho = float(np.clip(np.sum(r[1:] * r[:-1]) / max(float(np.sum(r * r)), 1e-300), 0.0, 0.95))
                x_on = float(xc[onset_k])
                # regression sd at the onset, inflated for correlated residuals (lag-1 AR: ripple, misfit)
                sd_line = sigma_l * math.sqrt((1.0 / nk + (x_on - mx) ** 2 / vxx) * (1 + rho) / (1 - rho))
                f_peak = my + b * (x_on - mx)
    n_stick = onset_k + 1 - n_pre if onset_k >= 0 else 0
    mu_static = sd_static = math.nan
    slip = onset_k >= 0 and math.isfinite(b) and b > 0
    x_onset = float(xs[onset_k]) if onset_k >= 0 else math.nan
    if slip:
        slide_len = float(xs[-1] - x_onset)
        if slide_len < ex.min_slide_mm * 1e-3:
            slip = False
            n_r = n - onset_k - 1
            if drop > 3.0 * sigma_l * math.sqrt(4.0 / n_stick + 1.0 / n_r):  # the drop's standard error
                flag(QualityFlag.NO_SLIP, f"breakaway at {x_onset * 1e3:.1f} mm leaves only {slide_len * 1e3:.1f} mm "
                     f"of sliding (need {ex.min_slide_mm:g} mm)")
            else:
                flag(QualityFlag.NO_SLIP, "no breakaway: the tangential force rises to the end of the drag (no peak)")
        elif b_r > 0.25 * b:
            # the sliding part must be flat compared with the stick ramp
            slip = False
            flag(QualityFlag.NO_SLIP, f"no breakaway: the tangential force keeps rising after {x_onset * 1e3:.1f} mm "
                 "like the stick ramp")
    elif no_peak:
        flag(QualityFlag.NO_SLIP, "no breakaway: the tangential force never drops below its stick ramp (no peak)")
    else:
        flag(QualityFlag.NO_SLIP, "no stick ramp followed by sliding in the tangential force")

    # ---------------------------------------------------------------- 6. static: peak force / Fn at the slip
    if slip:
        i_on = int(idx[onset_k])
        # Fn over the drag's contact run and the rest under load before it
        seg0 = int(idx[0])
        fn_slip, sd_fn = _fn_at_slip(fn[seg0: int(idx[-1]) + 1], i_on - seg0, noise_sd)
        mu_static = f_peak / fn_slip
        var_tare = float(bias_var[i_on])
        var_fn = sd_fn ** 2 + var_tare
        # + the slip point's location (likelihood spread) and resolution (the peak falls between samples)
        var_ft = sd_line ** 2 + var_tare + var_loc + (_ONSET_RESOLUTION * b * step) ** 2
        sd_static = math.sqrt(var_ft + mu_static ** 2 * var_fn) / fn_slip

    # ---------------------------------------------------------------- 7. kinetic window
    mu_kin = sd_kin = se_kin = slide_speed = math.nan
    n_kin = 0
    onset_ns = -1
    if onset_k >= 0:
        onset_ns = int(t[idx[onset_k]])
        phase[win_idx] = Phase.SLIDING
        phase[idx[n_pre: onset_k + 1]] = Phase.STICK
        phase[idx[onset_k]] = Phase.SLIP_ONSET
        moving = np.abs(speed) >= 0.5 * config.drag.speed_mm_s * 1e-3
        start_x = max(ex.kinetic_start_mm * 1e-3, x_onset + ex.onset_settle_mm * 1e-3)
        steady = win & moving & (travel >= start_x)
        steady[idx[: onset_k + 1]] = False
        # after a contact loss the contact re-sticks and reloads: not steady sliding until the stick
        # ramp's length and the settling margin have passed
        reload_m = (x_onset - xs[0]) + ex.onset_settle_mm * 1e-3
        for a, e in lost:
            steady &= ~((travel >= travel[a]) & (travel <= travel[e] + reload_m))
        kin_idx = np.flatnonzero(steady)
        n_kin = len(kin_idx)
        if n_kin:
            phase[kin_idx] = Phase.STEADY
            yk = -ft1_f[kin_idx] / fn_f[kin_idx]
            med = float(np.median(yk))
            sd_kin = float(1.4826 * np.median(np.abs(yk - med)))
            mu_kin, se_kin = _kinetic_level(travel[kin_idx], -ft1[kin_idx], fn[kin_idx], med,
                                            float(bias_var[kin_idx].mean()))
            slide_speed = float(np.median(np.abs(speed[kin_idx])))
    # direction: mean friction force against the motion within tolerance (over steady sliding, or
    # without one, over the loaded drag past kinetic_start_mm)
    dir_idx = np.flatnonzero(phase == Phase.STEADY) if n_kin else win_idx[travel[win_idx] >= ex.kinetic_start_mm * 1e-3]
    if len(dir_idx):
        fvec = np.array([float(ft1_f[dir_idx].mean()), float(ft2_f[dir_idx].mean())])
        if np.hypot(*fvec) > 0.01 * fn_mean:  # a friction force of at least mu = 0.01
            ang = math.degrees(math.atan2(abs(fvec[1]), -fvec[0]))
            if ang > ex.direction_tolerance_deg:
                flag(QualityFlag.DIRECTION_INCONSISTENT,
                     f"tangential force {ang:.0f} deg away from minus the drag direction")
    cos_dev = float(t1 @ t1_cmd)
    if move_len > 1e-4 and cos_dev < math.cos(math.radians(ex.direction_tolerance_deg)):
        flag(QualityFlag.DIRECTION_INCONSISTENT, f"the tool moved {math.degrees(math.acos(max(-1, min(1, cos_dev)))):.0f}"
             " deg away from the commanded drag direction")
    if n_stick < ex.min_stick_samples:
        flag(QualityFlag.TOO_FEW_SAMPLES, f"{n_stick} stick samples (need {ex.min_stick_samples})")
    if n_kin < ex.min_kinetic_samples:
        flag(QualityFlag.TOO_FEW_SAMPLES, f"{n_kin} steady-sliding samples (need {ex.min_kinetic_samples})")

    if math.isfinite(mu_static) and math.isfinite(mu_kin) and mu_static < mu_kin:
        # static friction is never below kinetic: a fitted peak under the sliding level means the
        # onset sits in a flat corner (mu_s ~ mu_k); the sliding level is then the better estimate
        mu_static = mu_kin
        sd_static = math.hypot(sd_static, se_kin)
    value, value_sd = (mu_static, sd_static) if ex.measurement == "static" else (mu_kin, se_kin)
    measurement = value if (math.isfinite(value) and (flags == QualityFlag.OK or force)) else None
    return FrictionResult(
        mu_static=mu_static, mu_static_sd=sd_static, mu_kinetic=mu_kin, mu_kinetic_sd=sd_kin, mu_kinetic_se=se_kin,
        n_stick=n_stick, n_kinetic=n_kin, normal_force_n=fn_mean, normal_force_cv=fn_cv,
        slide_speed_m_s=slide_speed, slip_onset_ns=onset_ns, slip_onset_travel_m=x_onset, flags=flags,
        reasons=tuple(reasons), measurement=measurement, measurement_sd=value_sd, phase=phase,
        **base)  # type: ignore[arg-type]


def _refine_onset(x: np.ndarray, f: np.ndarray, k: int, lo: int, a: float, b: float,
                  sigma: float) -> tuple[int, float]:
    """The last stick sample near the step model's ``k``: the hinge between the stick line ``a + b x``
    and a free straight descent over the next ``_HINGE_SAMPLES`` samples with the least squared error;
    and the variance (N^2) of the line's value at the hinge over the candidates, weighted by their
    likelihood (noise sd ``sigma``)."""
    right_end = min(len(f), k + 1 + _HINGE_SAMPLES)
    left0 = max(0, k - 4 * _HINGE_SAMPLES)
    r_line = (f - (a + b * x)) ** 2
    qs, costs = [], []
    for q in range(max(lo, k - _HINGE_SAMPLES), k + 1):
        xr, fr = x[q + 1: right_end], f[q + 1: right_end]
        if len(xr) < 3:
            continue
        dx, df = xr - xr.mean(), fr - fr.mean()
        sxx = float(dx @ dx)
        slope = float(dx @ df) / sxx if sxx > 0 else 0.0
        if slope > b:  # the descent must not climb faster than the ramp
            continue
        qs.append(q)
        costs.append(float(r_line[left0: q + 1].sum()) + float(df @ df) - slope * float(dx @ df))
    if not qs:
        return k, 0.0
    cost = np.array(costs)
    i = int(np.argmin(cost))
    w = np.exp(-(cost - cost[i]) / (2.0 * max(sigma, 1e-12) ** 2))
    dx = x[np.array(qs)] - x[qs[i]]
    return qs[i], float(np.sum(w * (b * dx) ** 2) / np.sum(w))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index pairs (stop exclusive) of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _kinetic_level(x: np.ndarray, f: np.ndarray, fnr: np.ndarray, mu0: float, bias_var: float) -> tuple[float, float]:
    """Kinetic coefficient and its standard error from the raw friction force ``f`` and raw normal force
    ``fnr`` (N) over steady sliding at travel ``x`` (m): the Huber M-estimate of ``mu`` in
    ``f = mu fnr + e`` with unweighted residuals (for Gaussian noise it is the ratio of sums
    ``sum f / sum fnr``, unbiased under noise on ``fnr``; large residuals count linearly), started at
    ``mu0``, scale from the residuals' MAD; a fixed number of reweighting steps (deterministic). The se:
    the linearised variance with residual scores summed over 2 mm blocks of travel (batch means:
    ripple and Fn coupling are correlated), plus the tare's bias error on Ft and Fn."""
    mu = mu0
    for _ in range(4):
        r = f - mu * fnr
        s = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-9)
        w = np.minimum(1.0, _HUBER_K * s / np.maximum(np.abs(r), 1e-300))
        mu = float(np.dot(w, f) / np.dot(w, fnr))
    r = f - mu * fnr
    psi = np.clip(r, -_HUBER_K * s, _HUBER_K * s)
    dpsi = np.abs(r) <= _HUBER_K * s
    blk = np.floor((x - x[0]) / _KINETIC_BLOCK_M).astype(np.int64)
    sums = np.bincount(blk, weights=psi)
    counts = np.bincount(blk)
    nb = int(np.sum(counts > 0))
    denom = float(np.dot(dpsi, fnr))
    if nb >= 3:
        var_stat = float(np.sum(sums ** 2)) / denom ** 2 * nb / (nb - 1)
    else:
        var_stat = float(np.dot(psi, psi)) / denom ** 2
    fn_mean = float(np.mean(fnr))
    var_tare = bias_var * (1.0 + mu * mu) / (fn_mean * fn_mean)
    return mu, math.sqrt(var_stat + var_tare)


def _fn_at_slip(seg: np.ndarray, k: int, noise_sd: float) -> tuple[float, float]:
    """Normal force (N) at sample ``k`` of the raw normal force ``seg`` (a contact run) and its sd:
    transform-domain denoising. ``seg``'s orthonormal DCT-II (its even extension has no jump at the
    ends, so a smooth signal's energy stays in few coefficients) keeps the coefficients above
    ``_FN_DCT_THRESHOLD`` noise sd (signal: the load level, the force controller's fluctuation at
    whatever frequencies it has), their neighbours above ``_FN_DCT_LOW`` noise sd (the leakage of a
    line between DCT frequencies) and the lowest three (the level and trend); the rest is noise.
    Variance: the kept coefficients' noise at ``k``, plus the dropped coefficients' excess over the
    noise (a sinusoid's leakage below the threshold), the sum times ``_FN_SD_FACTOR`` for the
    keep-or-drop choice near the threshold."""
    n = len(seg)
    c = dct(seg, norm="ortho")
    keep = np.abs(c) > _FN_DCT_THRESHOLD * noise_sd
    keep[:3] = True
    # a spectral line between two DCT frequencies leaks into its neighbours: keep those above a lower
    # threshold too (hysteresis), or the leakage cut off biases the value at k
    near = binary_dilation(keep, structure=np.ones(2 * _FN_DCT_NEIGHBOURS + 1, bool))
    keep |= near & (np.abs(c) > _FN_DCT_LOW * noise_sd)
    j = np.arange(n)
    phi = np.cos(np.pi * j * (2 * k + 1) / (2 * n)) * math.sqrt(2.0 / n)  # the DCT-II basis at sample k
    phi[0] = math.sqrt(1.0 / n)
    value = float(np.dot(c[keep], phi[keep]))
    s2 = noise_sd ** 2
    var = s2 * float(np.sum(phi[keep] ** 2)) + max(float(np.sum((c[~keep] ** 2 - s2) * phi[~keep] ** 2)), 0.0)
    return value, _FN_SD_FACTOR * math.sqrt(var)
