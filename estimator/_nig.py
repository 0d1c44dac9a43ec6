"""Shared numerics: Normal-Inverse-Gamma priors, Student-t predictives and their mixtures.

Parameter names follow the seed (and ``docs``' estimator-math spec):
``NIG(mu, sigma^2 | tau, kappa, beta, gamma)`` with ``mu | sigma^2 ~ N(tau, sigma^2/kappa)``
and ``sigma^2 ~ InvGamma(shape=beta, scale=gamma)``. The predictive of one measurement is
Student-t with ``2 beta`` degrees of freedom, location ``tau`` and
``scale^2 = gamma (kappa + 1) / (beta kappa)``.

Everything here is vectorised numpy on float64 arrays whose last axis is the class axis
``k``; nothing loops over voxels.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import special

# ------------------------------------------------------------------ numeric ranges
# Inputs outside these ranges are refused with ValueError (docs/estimator.md, "Numeric ranges",
# is the table of them). Inside them every computation stays finite in float64: the widest
# products are (psi - tau)^2 / s^2 <= (2e9)^2 / (1e-9)^2 = 4e36 and alpha_0^2 <= (k 1e9)^2, far
# below float64's 1.8e308, and the smallest, s^2 (beta - 1) >= 1e-18 * 5e-7, far above its 2e-308.

#: largest magnitude of a property value: a touch, a class or component mean, a decision threshold
VALUE_MAX = 1e9
#: smallest and largest class / component standard deviation (the table's unit)
STD_MIN, STD_MAX = 1e-9, 1e9
#: largest standard error of a touch (se >= 0)
SE_MAX = 1e9
#: range of a Dirichlet parameter alpha (1 + label counts)
ALPHA_MIN, ALPHA_MAX = 1e-6, 1e9
#: range of the prior pseudo-count kappa0 of a class mean
KAPPA0_MIN, KAPPA0_MAX = 1e-6, 1e9
#: largest prior strength nu (beta0 = nu / 2; nu must also exceed 2)
STRENGTH_MAX = 1e9
#: largest measurement count n of a fitted table's class, and of a belief's touches
COUNT_MAX = 1e9
#: range of a fitted table's trust t (kappa0 = t n_c)
TRUST_MIN, TRUST_MAX = 1e-6, 1.0e3
#: range of a stored NIG state (PopulationBelief.from_state): kappa, beta, gamma
STATE_KAPPA = (1e-6, 1e12)
STATE_BETA = (1.0 + 1e-6, 1e12)
STATE_GAMMA = (1e-40, 1e40)


def check_range(name: str, v: Any, lo: float, hi: float, *, lo_open: bool = False) -> np.ndarray:
    """``v`` as a float64 array with every entry finite and in ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``), else a one-line ``ValueError`` naming the first bad entry and the range."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} is not a number or numeric array") from None
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(a) & ((a > lo) if lo_open else (a >= lo)) & (a <= hi)
    if not np.all(ok):
        bad = a[~ok] if a.ndim else a
        idx = tuple(int(i) for i in np.argwhere(~ok)[0]) if a.ndim else ()
        at = f"{list(idx)}" if a.ndim else ""
        br = "(" if lo_open else "["
        raise ValueError(f"{name}{at}={float(np.ravel(bad)[0])!r} is outside {br}{lo:g}, {hi:g}]")
    return a


LOG_2PI = math.log(2.0 * math.pi)
LOG_PI = math.log(math.pi)


def prior_params(mean: np.ndarray, std: np.ndarray, kappa0: float, strength: float):
    """Per-class NIG prior from a class table (spec, "Property prior per class").

    ``tau = m``, ``kappa = kappa0``, ``beta = strength / 2``, ``gamma = s^2 (beta - 1)``
    so that ``E[sigma^2] = s^2`` exactly. Requires ``kappa0 > 0`` and ``strength > 2``
    (``E[sigma^2]`` exists only for ``beta > 1``).

    Returns ``(tau (k,), kappa0 float, beta0 float, gamma (k,))``.
    """
    kappa0 = check_kappa0(kappa0)
    strength = check_strength(strength)
    beta0 = 0.5 * strength
    gamma0 = np.asarray(std, dtype=np.float64) ** 2 * (beta0 - 1.0)
    return np.asarray(mean, dtype=np.float64), kappa0, beta0, gamma0


def _positive_scalar(name: str, v: Any) -> float:
    if isinstance(v, (bool, np.bool_)):
        raise ValueError(f"{name}={v!r} is not a number")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={v!r} is not a number") from None
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"{name}={v!r} must be finite and > 0")
    return f


def check_kappa0(v: Any) -> float:
    """The prior pseudo-count ``kappa0`` as a float in ``[KAPPA0_MIN, KAPPA0_MAX]``, else ``ValueError``."""
    _positive_scalar("kappa0", v)
    return float(check_range("kappa0", v, KAPPA0_MIN, KAPPA0_MAX))


def check_strength(v: Any) -> float:
    """The prior strength ``nu`` as a float in ``(2, STRENGTH_MAX]``, else ``ValueError``."""
    f = _positive_scalar("strength", v)
    if not f > 2.0:
        raise ValueError(f"strength={v!r} must be > 2 (the prior's shape beta = strength/2 must exceed 1)")
    return float(check_range("strength", f, 2.0, STRENGTH_MAX, lo_open=True))


def check_alpha(alpha: Any, k: int, name: str = "alpha") -> np.ndarray:
    """``alpha`` as float64 ``(..., k)`` with every entry finite and > 0, else ``ValueError``."""
    try:
        a = np.array(alpha, dtype=np.float64)  # a copy: callers may keep mutating theirs
    except (TypeError, ValueError):
        raise ValueError(f"{name} is not a numeric array") from None
    if a.ndim == 0 or a.shape[-1] != k:
        raise ValueError(f"{name} has shape {a.shape}; its last axis must be the {k} classes")
    bad = ~(np.isfinite(a) & (a > 0))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}{list(idx)}={a[idx]!r}: Dirichlet parameters must be finite and > 0")
    check_range(name, a, ALPHA_MIN, ALPHA_MAX)
    return a


def readonly(a: np.ndarray) -> np.ndarray:
    """Mark ``a`` read-only (in place) and return it."""
    a.setflags(write=False)
    return a


def log_normalise(logw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(log_norm (...,), probs (..., k))`` of unnormalised log weights over the last axis.

    A lean logsumexp (scipy's is several times slower on large batches). Rows that are
    ``-inf`` everywhere give ``log_norm = -inf`` and NaN probabilities; callers exclude them.
    """
    m = np.max(logw, axis=-1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    p = np.subtract(logw, m)
    np.exp(p, out=p)
    s = np.sum(p, axis=-1, keepdims=True)
    p /= s
    lognorm = np.log(s[..., 0]) + m[..., 0]
    return lognorm, p


# ln Γ(b + 1/2) - ln Γ(b) - (1/2) ln b  ~  sum_n c_n b^-n (n odd), with
# c_n = (2^-n - 2) B_{n+1} / (n (n + 1))  (B: Bernoulli numbers; the asymptotic expansion of
# a ratio of gamma functions, e.g. DLMF 5.11.13 with Bernoulli polynomials B_{n+1}(1/2)).
# Truncated after n = 13: the next term is 0.059 / b^15 (< 2e-15 for b >= 8).
_HALF_RATIO = (
    -1.0 / 8.0,
    1.0 / 192.0,
    -1.0 / 640.0,
    17.0 / 14336.0,
    -31.0 / 18432.0,
    (2.0**-11 - 2.0) * (-691.0 / 2730.0) / 132.0,
    (2.0**-13 - 2.0) * (7.0 / 6.0) / 182.0,
)


def half_lgamma_ratio(beta: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``lnGamma(beta + 1/2) - lnGamma(beta)``, elementwise.

    For beta >= 8 an asymptotic series (absolute error < 2e-15, and no cancellation
    between two large gammaln values); below that, scipy's gammaln.
    """
    b = np.asarray(beta, dtype=np.float64)
    if b.size and np.min(b) >= 8.0:
        return _half_ratio_series(b, out)
    res = special.gammaln(b + 0.5) - special.gammaln(b)
    big = b >= 8.0
    if big.any():
        res[big] = _half_ratio_series(b[big])
    if out is not None:
        out[...] = res
        return out
    return res


def _half_ratio_series(b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    # for b >= 20 the terms after n = 9 are below 2e-17: drop them
    coefs = _HALF_RATIO if b.size == 0 or np.min(b) < 20.0 else _HALF_RATIO[:5]
    ib = np.divide(1.0, b)
    ib2 = ib * ib
    acc = np.multiply(ib2, coefs[-1], out=out)
    for c in coefs[-2:0:-1]:
        acc += c
        acc *= ib2
    acc += _HALF_RATIO[0]
    acc *= ib
    np.log(b, out=ib)
    ib *= 0.5
    acc += ib
    return acc


def to_user(a_t: np.ndarray, batch_shape: tuple[int, ...]) -> np.ndarray:
    """Class-major ``(k, m)`` internal array as a ``(*batch_shape, k)`` view."""
    return np.moveaxis(a_t.reshape((a_t.shape[0],) + tuple(batch_shape)), 0, -1)


def to_internal(a: np.ndarray) -> np.ndarray:
    """``(..., k)`` array as a contiguous class-major ``(k, m)`` copy."""
    a = np.asarray(a, dtype=np.float64)
    return np.ascontiguousarray(np.moveaxis(a, -1, 0)).reshape(a.shape[-1], -1)


def lse0(lw: np.ndarray, out_probs: bool = False):
    """logsumexp over axis 0 of a class-major ``(k, m)`` array, in place (``lw`` is overwritten).

    Returns ``log_norm (m,)``, and with ``out_probs`` leaves the normalised probabilities in ``lw``.
    """
    mx = np.max(lw, axis=0)
    mx[~np.isfinite(mx)] = 0.0
    lw -= mx
    np.exp(lw, out=lw)
    s = np.sum(lw, axis=0)
    if out_probs:
        lw /= s
    np.log(s, out=s)
    s += mx
    return s


CHUNK = 8192  # voxels per block in the batched updates: the temporaries stay in L2 cache


def t_logpdf(x, tau, kappa, beta, gamma):
    """Log density of the NIG predictive (Student-t, 2 beta dof) at ``x`` (broadcast)."""
    q = kappa / (kappa + 1.0)
    z = x - tau
    return (
        half_lgamma_ratio(np.broadcast_to(beta, np.broadcast(x, tau, kappa, beta, gamma).shape))
        - 0.5 * (LOG_2PI + np.log(gamma / q))
        - (beta + 0.5) * np.log1p(0.5 * q * z * z / gamma)
    )


def t_scale(kappa, beta, gamma):
    """Scale of the Student-t predictive."""
    return np.sqrt(gamma * (kappa + 1.0) / (beta * kappa))


def t_var(kappa, beta, gamma):
    """Variance of the Student-t predictive (finite for beta > 1)."""
    return gamma * (kappa + 1.0) / (kappa * (beta - 1.0))


# ------------------------------------------------------------------ mixtures of t's
def mix_mean(w, tau):
    """Mean of ``sum_j w_j t_j``."""
    return np.sum(w * tau, axis=-1)


def mix_var(w, tau, kappa, beta, gamma):
    """Variance of the mixture, in centred form (sum w (var_j + (tau_j - mean)^2))."""
    m = mix_mean(w, tau)
    d = tau - m[..., None]
    return np.sum(w * (t_var(kappa, beta, gamma) + d * d), axis=-1)


def mix_logpdf(x, logw, tau, kappa, beta, gamma):
    """Log density of the mixture at ``x`` (broadcast against the batch shape)."""
    x = np.asarray(x, dtype=np.float64)[..., None]
    lp = logw + t_logpdf(x, tau, kappa, beta, gamma)
    return special.logsumexp(lp, axis=-1)


def mix_cdf(x, w, tau, kappa, beta, gamma):
    """``P(psi <= x)`` under the mixture."""
    x = np.asarray(x, dtype=np.float64)[..., None]
    z = (x - tau) / t_scale(kappa, beta, gamma)
    return np.clip(np.sum(w * special.stdtr(2.0 * beta, z), axis=-1), 0.0, 1.0)


def mix_quantile(q, w, tau, kappa, beta, gamma, iters: int = 80):
    """Inverse CDF of the mixture by vectorised bisection.

    The root lies between the smallest and the largest component quantile (at the
    smallest one every component CDF is <= q, at the largest >= q). 80 halvings shrink
    the bracket below one ulp for any finite bracket.
    """
    q = np.asarray(q, dtype=np.float64)
    if np.any(~np.isfinite(q) | (q <= 0.0) | (q >= 1.0)):
        bad = float(q[~np.isfinite(q) | (q <= 0) | (q >= 1)].ravel()[0])
        raise ValueError(f"quantile level q={bad!r} must be in (0, 1)")
    scale = t_scale(kappa, beta, gamma)
    df = 2.0 * np.broadcast_to(beta, np.broadcast(tau, beta).shape)
    comp = tau + scale * special.stdtrit(df, q[..., None])
    lo = np.min(comp, axis=-1)
    hi = np.max(comp, axis=-1)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        below = mix_cdf(mid, w, tau, kappa, beta, gamma) < q
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
        if np.all(hi - lo <= 4 * np.finfo(float).eps * np.maximum(np.abs(lo), np.abs(hi))):
            break
    return 0.5 * (lo + hi)


def batch_psi(psi: np.ndarray, batch_shape: tuple[int, ...]) -> np.ndarray:
    """Broadcast ``psi`` to the batch shape (it may not add axes), else ``ValueError``."""
    try:
        out = np.broadcast_to(psi, batch_shape)
    except ValueError:
        raise ValueError(f"psi of shape {np.shape(psi)} does not broadcast to the batch shape {batch_shape}") from None
    return out


def touch_sequence(psis: Any, ses: Any = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(psi_t, se_t)`` pairs of a sequence of touches along the first axis of ``psis``; ``ses`` is
    ``None`` (all 0), a scalar (the same for all) or one per touch along the same first axis."""
    ps = np.asarray(psis, dtype=np.float64)
    es = np.asarray(0.0 if ses is None else ses, dtype=np.float64)
    if es.ndim == 0:
        es = np.full(ps.shape[:1], float(es))
    if es.shape[:1] != ps.shape[:1]:
        raise ValueError(f"ses has {es.shape[:1]} entries along the touches' axis, psis {ps.shape[:1]}")
    return list(zip(ps, es))


class BatchedBelief:
    """What the batched beliefs (``PopulationBelief``, ``RegionBelief``) share: a class table,
    a batch shape, and the prior's ``kappa0`` / ``strength`` overrides (None: the table's).
    Subclasses define ``table``, ``kappa0``, ``strength`` and :attr:`batch_shape`."""

    __slots__ = ()
    table: Any
    kappa0: float | None
    strength: float | None

    @property
    def batch_shape(self) -> tuple[int, ...]:
        raise NotImplementedError

    @property
    def k(self) -> int:
        """Number of classes."""
        return int(self.table.k)

    def __len__(self) -> int:
        if not self.batch_shape:
            raise TypeError(f"len() of an unbatched {type(self).__name__}")
        return self.batch_shape[0]

    def _mix(self) -> tuple[np.ndarray, ...]:
        """The predictive mixture: weights and the per-class NIG parameters (``mix_cdf``'s arguments)."""
        raise NotImplementedError

    def logpdf(self, x: Any) -> np.ndarray:
        raise NotImplementedError

    def pdf(self, x: Any) -> np.ndarray:
        """Predictive density of the next measurement at ``x`` (broadcast against the batch)."""
        return np.exp(self.logpdf(x))

    def prob_below(self, x: Any) -> np.ndarray:
        """``P(psi < x)`` for the next measurement (e.g. ``P(mu < 0.25)``)."""
        return mix_cdf(x, *self._mix())

    def quantile(self, q: Any) -> np.ndarray:
        """Predictive quantile at level ``q`` in (0, 1)."""
        return mix_quantile(q, *self._mix())

    def _repr(self, extra: str) -> str:
        k0 = "table" if self.kappa0 is None else f"{self.kappa0:g}"
        st = "table" if self.strength is None else f"{self.strength:g}"
        return (f"{type(self).__name__}(table={self.table.name!r}, batch_shape={self.batch_shape}, "
                f"kappa0={k0}, strength={st}, {extra})")

