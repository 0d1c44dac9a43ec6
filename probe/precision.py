"""How precise a probe can be with a given sensor, and the probe settings that reach a precision goal.

Pure and cheap (no hardware, no traces): used by ``feelit ft`` after it has measured a sensor's
noise, and by ``bench/bench_friction.py`` to choose each row's settings.

The model is the noise floor of :func:`probe.friction.extract_friction` (the argument, with the
measurements behind each factor, is in docs/readme/friction2.md). For white force noise of sd
``sigma`` (N, per axis) at ``rate_hz``, a target normal force ``Fn`` (N), drag speed ``v`` and
tares of ``T`` s each:

* **tare term** (the bias error of the two tares, interpolated over the drag):
  ``sigma / sqrt(rate T) x 0.71 x sqrt(1 + mu^2) / Fn``;
* **static**: the peak is the end of the stick line, fitted over the ramp's
  ``n = mu_s Fn / k_tip x rate / v`` samples: ``sigma sqrt(3 / n) / Fn``, times
  ``STATIC_FACTOR`` for the slip location; Fn at the slip, estimated to ``FN_FACTOR x sigma x
  sqrt(v / 10 mm/s)`` (the kept DCT lines' noise falls with the samples of the run), which adds
  ``mu_s`` times its relative error; both in quadrature with the tare term;
* **kinetic**: ``sigma sqrt(1 + mu^2) / (Fn sqrt(n_kin))`` over ``n_kin = rate (L - 7 mm) / v``
  samples of steady sliding (the 5 mm start and the onset margin), times ``KINETIC_FACTOR``, in
  quadrature with the tare term.

The worst of 20 probes is about ``WORST_FACTOR`` sd (measured 2.2-2.7 on the bench's rows). The
worst case of the envelope is taken: the stiffest tip, and the lower or the upper end of the
static coefficient (a short ramp at the lower, the Fn term at the upper) for the static, the
highest kinetic coefficient for the kinetic. Against the bench's median reported static sd at the
default settings (each row's own coefficient, the stiffest tip): 0.97-1.36 times it on the flange
sensor at 0.5 and 1.5 N (0.15 row at 0.5 N: 1.00), 0.69-1.61 times on the UR sensor (its 1.0
row is the one underestimated; the envelope's maximum over both ends of mu_s still exceeds it).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

__all__ = ["Envelope", "Goals", "Prediction", "Recommendation", "predict", "recommend",
           "STATIC_FACTOR", "FN_FACTOR", "KINETIC_FACTOR", "WORST_FACTOR"]

#: the static sd over the stick line's end alone: 1.02-1.26 where measured (the 0.15 row at 0.5 N at
#: three settings; the rest is the slip location)
STATIC_FACTOR = 1.25
#: Fn at the slip point, rms error over sigma at 10 mm/s (0.08-0.20 over the bench's 0.5 and 1.5 N
#: flange rows, median 0.11: docs/readme/friction2.md)
FN_FACTOR = 0.13
#: the kinetic se over the white-noise bound: within 15 % (ripple, Fn coupling)
KINETIC_FACTOR = 1.15
#: the worst of 20 errors over the row's median sd (typically 2.2-2.5, up to 2.7 seen)
WORST_FACTOR = 2.5
_TARE_WEIGHT = 0.71  # sqrt((1 - f)^2 + f^2) at f = 1/2: the drag half-way between the two tares
_KINETIC_LOST_M = 0.007  # drag travel before steady sliding is counted (5 mm start + the onset margin)

SPEEDS_MM_S = (10.0, 8.0, 6.0, 5.0, 4.0, 3.0, 2.5, 2.0)
TARES_S = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0)


@dataclass(frozen=True)
class Envelope:
    """The surfaces and tool a recommendation must hold for (the bench's generator's ranges)."""

    mu_static_min: float = 0.15
    mu_static_max: float = 1.0
    mu_kinetic_max: float = 1.0
    tip_stiffness_max_n_m: float = 3000.0


@dataclass(frozen=True)
class Goals:
    """Worst-case errors (of 20 probes) to reach: static and kinetic coefficient (the issue's goals:
    0.02 and 0.01 up to 0.5 N of noise; 0.05 static at 1.5 N)."""

    static: float = 0.02
    kinetic: float = 0.01

    def __post_init__(self) -> None:
        for name in ("static", "kinetic"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"goal {name} must be a positive number, got {v!r}")


@dataclass(frozen=True)
class Prediction:
    """Predicted sd (static) and standard error (kinetic) of one probe, their worst of 20, and the
    probe's length in time (s: both tares and the drag; the approach and retract are left out)."""

    static_sd: float
    kinetic_se: float
    static_worst: float
    kinetic_worst: float
    seconds: float

    def meets(self, goals: Goals) -> bool:
        return self.static_worst <= goals.static and self.kinetic_worst <= goals.kinetic


@dataclass(frozen=True)
class Recommendation:
    """The cheapest settings found (``overrides``: ``--set`` keys and values), what they predict, and
    whether they meet the goals (if not, the most precise settings of the grid)."""

    overrides: dict[str, float]
    prediction: Prediction
    met: bool

    def set_flags(self) -> str:
        return " ".join(f"--set {k}={v:g}" for k, v in self.overrides.items())


def _check_noise(noise_n: float, rate_hz: float) -> None:
    if not (math.isfinite(noise_n) and noise_n > 0):
        raise ValueError(f"noise must be a positive force sd (N), got {noise_n!r}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate must be positive (Hz), got {rate_hz!r}")


def predict(noise_n: float, rate_hz: float, config: Any, envelope: Envelope = Envelope()) -> Prediction:
    """The noise floor of a probe with ``config`` (a :class:`~probe.config.ProbeConfig`: its target
    force, drag length and speed, tare length) on a sensor of ``noise_n`` (N, per-axis sd of one
    sample) at ``rate_hz``, for the worst case of ``envelope`` (module docstring)."""
    _check_noise(noise_n, rate_hz)
    fn = float(config.load.target_force_n)
    v = float(config.drag.speed_mm_s) * 1e-3
    length = float(config.drag.length_mm) * 1e-3
    tare_s = float(config.tare.duration_s)
    two_tares = bool(config.tare.post_tare)
    n_tare = rate_hz * tare_s
    weight = _TARE_WEIGHT if two_tares else 1.0

    def tare_term(mu: float) -> float:
        return noise_n / math.sqrt(n_tare) * weight * math.sqrt(1.0 + mu * mu) / fn

    def static_sd(mu_s: float) -> float:
        n_ramp = max(mu_s * fn / envelope.tip_stiffness_max_n_m * rate_hz / v, 3.0)
        ramp = STATIC_FACTOR * noise_n * math.sqrt(3.0 / n_ramp) / fn
        fn_term = mu_s * FN_FACTOR * noise_n * math.sqrt(v / 0.010) / fn
        return math.sqrt(ramp * ramp + fn_term * fn_term + tare_term(mu_s) ** 2)

    static = max(static_sd(envelope.mu_static_min), static_sd(envelope.mu_static_max))
    mu_k = envelope.mu_kinetic_max
    n_kin = max(rate_hz * (length - _KINETIC_LOST_M) / v, 1.0)
    kinetic = math.hypot(KINETIC_FACTOR * noise_n * math.sqrt(1.0 + mu_k * mu_k) / (fn * math.sqrt(n_kin)),
                         tare_term(mu_k))
    seconds = (2.0 if two_tares else 1.0) * tare_s + length / v
    return Prediction(static, kinetic, WORST_FACTOR * static, WORST_FACTOR * kinetic, seconds)


def recommend(noise_n: float, rate_hz: float, config: Any, goals: Goals = Goals(),
              envelope: Envelope = Envelope()) -> Recommendation:
    """The shortest probe (in time) whose predicted worst case meets ``goals`` for a sensor of
    ``noise_n`` (N) at ``rate_hz``: drag speeds of :data:`SPEEDS_MM_S` no faster than ``config``'s,
    tare lengths of :data:`TARES_S` no shorter than ``config``'s, within ``safety.max_duration_s``
    (the config's nominal probe). The contact force is left as it is
    (it must suit the surface: raising it helps both coefficients, see docs/probe.md). When no
    setting meets the goals, the one with the smallest worst case relative to the goals."""
    _check_noise(noise_n, rate_hz)
    v0, t0 = float(config.drag.speed_mm_s), float(config.tare.duration_s)
    speeds = [v0] + [v for v in SPEEDS_MM_S if v < v0]
    tares = [t0] + [t for t in TARES_S if t > t0]
    best: tuple[float, dict[str, float], Prediction] | None = None
    closest: tuple[float, dict[str, float], Prediction] | None = None
    for v in speeds:
        for t in tares:
            cfg = dataclasses.replace(config, drag=dataclasses.replace(config.drag, speed_mm_s=v),
                                      tare=dataclasses.replace(config.tare, duration_s=t))
            if cfg.nominal_duration_s() > cfg.safety.max_duration_s:
                continue  # feelit probe would refuse it (safety.max_duration_s)
            p = predict(noise_n, rate_hz, cfg, envelope)
            over = {k: val for k, val, old in (("drag.speed_mm_s", v, v0), ("tare.duration_s", t, t0)) if val != old}
            if p.meets(goals) and (best is None or p.seconds < best[0]):
                best = (p.seconds, over, p)
            ratio = max(p.static_worst / goals.static, p.kinetic_worst / goals.kinetic)
            if closest is None or ratio < closest[0]:
                closest = (ratio, over, p)
    if best is not None:
        return Recommendation(best[1], best[2], True)
    if closest is None:  # the config's own settings are already over its time limit
        return Recommendation({}, predict(noise_n, rate_hz, config, envelope), False)
    return Recommendation(closest[1], closest[2], False)
