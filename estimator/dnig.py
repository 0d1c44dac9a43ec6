"""Model A: the population model, the seed's Algorithm 1 (Dirichlet x NIG moment matching).

Each measurement is an independent draw from the mixture ``sum_j w_j N(mu_j, sigma_j^2)``
with unknown class proportions ``w`` (e.g. "what share of doors are push doors?").
Prior ``Dir(w | alpha) prod_i NIG_i``. One measurement ``psi`` makes the exact posterior
a k-term mixture with responsibilities ``c_j ∝ (alpha_j/alpha_0) t_j(psi)``; Algorithm 1
projects it back onto one Dirichlet x NIG product by matching moments:

* Dirichlet, default (``dirichlet_projection="mean"``): one precision for all classes,
  which keeps every ``E[w_i]`` exactly and the sum of the second moments. With
  ``A = alpha_0`` this simplifies (our algebra, exact) to::

      alpha_i' = (alpha_i + c_i) * N / (N + (A + 2) sum_j c_j (1 - c_j))
      N = sum_j alpha_j (A - alpha_j) + 2 sum_j alpha_j (1 - c_j)

  in which every term is non-negative (no cancellation).
* Dirichlet, ``"seed"``: the seed's eq. 26, each class its own precision
  ``alpha_i' = E[w_i](E[w_i] - E[w_i^2]) / (E[w_i^2] - E[w_i]^2)``, which equals
  ``(alpha_i + c_i)(alpha_i (A + 1 - alpha_i) + c_i (A - 2 alpha_i)) /
  ((alpha_i + 2 c_i)(A + 1 - alpha_i) - c_i^2 (A + 2))``. It does not keep the mean.
* NIG_i: the updated NIG with probability ``c_i``, the old one otherwise; match
  ``E[mu]``, ``E[sigma^2]``, ``E[1/sigma^2]`` and ``E[mu^2/sigma^2]`` (spec formulas).
  ``beta' = x/(x-1)`` with ``x = E[sigma^2]E[1/sigma^2] >= 1`` loses about ``beta * eps``
  relative precision to the subtraction (``x - 1 ~ 1/(beta-1)``): 1e-14 at the prior's beta = 20.

One guard, not in the spec: the spec's ``kappa' = 1 / (E[mu^2/sigma^2] - E[mu]^2 E[1/sigma^2])``
can be negative (no NIG has those four moments) after a surprising measurement with an
intermediate responsibility, because ``E[mu^2/sigma^2]`` is not centred (the term
``2 c (1-c) tau' d (Pu - Pp)`` grows with the location ``tau'``). The denominator is
therefore floored at half the mean of the two components' ``1/kappa``
(``(c/(kappa+1) + (1-c)/kappa) / 2``): one touch can at most double the location precision.
Measured on 100,000 seeded friction voxels touched with values drawn from their classes,
the spec's value is below the floor for about 2e-4 of the voxel-classes (it is below the
un-halved mean for 23% of them, but mostly by < 1%, so halving keeps the spec's formula
almost everywhere, and ~1e-5 are <= 0); on the seed's door data it never acts. ``PopulationBelief.kappa_floored`` shows where it
acted in the last touch.

Posterior predictive of the property: the mixture of Student-t's with weights
``alpha_i / alpha_0``.

**Measurement noise** (``touch(psi, se)``): as in the region model, a measurement with standard
error ``se`` is treated as a precision-weighted observation, ``psi | mu, sigma^2 ~ N(mu, sigma^2/w_j)``
with ``w_j = s_j^2 / (s_j^2 + se^2)`` (``s_j^2`` the class prior's ``E[sigma^2]``; exact where
``sigma^2 = s_j^2``). The conjugate update is then ``kappa_u = kappa + w``,
``tau_u = tau + w (psi - tau)/(kappa + w)``, ``gamma_u = gamma + kappa w (psi - tau)^2 / (2 (kappa + w))``,
``beta_u = beta + 1/2``, the predictive a Student-t of scale^2 ``gamma (kappa + w)/(beta kappa w)``, and
Algorithm 1's moment matching is unchanged (its ``1/kappa_u`` term becomes ``1/(kappa + w)``).
``se = 0`` runs the noise-free kernel, bit for bit.

**Mixture tables are refused** (``ValueError``). Expanding each class's components into
sub-classes of the Dirichlet would be exact for the class shares (the Dirichlet's aggregation
property) but not for the table: the component weights, known from hundreds of measurements,
would become Dirichlet shares whose precision is the class's ``alpha_j`` (about 1 without vision),
so the first few measurements would rewrite the class's shape, and no Dirichlet x NIG product can
say "class shares uncertain, shapes within a class known". Model A's question (the share of a
population) is also the one where a class is rarely a mixture of surfaces; use the region model
for mixture tables.

:func:`exact_population_posterior` computes the exact posterior by enumerating the
``k^n`` class assignments of ``n`` measurements (each a product of conjugate updates),
for measuring what moment matching costs.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import _nig
from .table import MaterialTable

__all__ = ["PopulationBelief", "exact_population_posterior", "ExactPopulationPosterior"]

_PROJECTIONS = ("mean", "seed")


def _check_touched(outs: list[np.ndarray], le: np.ndarray, x: np.ndarray) -> None:
    """``ValueError`` unless Algorithm 1's result is a usable state: every ``alpha, kappa, gamma`` finite
    and > 0, ``beta`` finite and > 1, a finite log evidence and a finite predictive variance.

    Moment matching subtracts nearly equal moments (``beta' = x/(x - 1)``); a touch some 1e8
    standard deviations from every class (a table of std ~1e-9 touched at its range's other end)
    loses every digit, which would give NaN. The region model is exact there.
    """
    A, T, Kp, B, G = outs
    with np.errstate(all="ignore"):
        # fast path, reductions only: every value finite and in its domain, and a bound on the
        # predictive variance, max(gamma) (1 + 1/min(kappa)) / min(beta - 1) + (max - min tau)^2, finite
        a_total = float(np.sum(A))  # >= every alpha_0 once all alpha > 0
        total = a_total + float(np.sum(T) + np.sum(le))
        kmin, bmin, gmin, gmax = float(np.min(Kp)), float(np.min(B)), float(np.min(G)), float(np.max(G))
        spread = float(np.max(T) - np.min(T)) ** 2
        if (math.isfinite(total) and float(np.min(A)) > 0 and kmin > 0 and bmin > 1 and gmin > 0
                and math.isfinite(gmax * (1.0 + 1.0 / kmin) / (bmin - 1.0) + spread) and float(np.max(Kp)) < math.inf
                and float(np.max(B)) < math.inf and a_total <= 1e300):
            return
        ok = (np.isfinite(A) & (A > 0) & np.isfinite(T) & np.isfinite(Kp) & (Kp > 0) & np.isfinite(B) & (B > 1)
              & np.isfinite(G) & (G > 0)).all(axis=0) & np.isfinite(le)
        if ok.all():
            ok &= np.isfinite(_nig.mix_var((A / A.sum(axis=0)).T, T.T, Kp.T, B.T, G.T)) & (A.sum(axis=0) <= 1e300)
    if not ok.all():
        i = int(np.argmin(ok))
        raise ValueError(f"touch psi={float(x[i])!r}: the population model's moment matching lost all precision "
                         "(the touch is too many standard deviations from every class); use the region model")


class PopulationBelief(_nig.BatchedBelief):
    """Batched model-A belief ``Dir(w|alpha) prod_i NIG_i``. Immutable.

    Attributes (read-only arrays, shape ``(..., k)``): ``alpha``, ``tau``, ``kappa``,
    ``beta``, ``gamma``; ``log_evidence`` ``(...)``: log predictive density of the last
    measurement (0 before any); ``kappa_floored`` ``(..., k)`` bool: where the kappa
    guard acted in the last touch (see the module docstring).

    Internally the state is class-major ``(k, m)``, ``m = prod(batch_shape)``; the
    properties are ``(..., k)`` views of it.
    """

    __slots__ = ("table", "kappa0", "strength", "dirichlet_projection", "_shape", "_A", "_T", "_K",
                 "_B", "_G", "_log_ev", "_floored")

    def __init__(self, *_a: Any, **_k: Any) -> None:
        raise TypeError("use PopulationBelief.from_vision / from_state")

    @classmethod
    def _new(cls, table, kappa0, strength, projection, shape, A, T, K, B, G, log_ev, floored=None):
        self = object.__new__(cls)
        for name, v in (("table", table), ("kappa0", None if kappa0 is None else float(kappa0)),
                        ("strength", None if strength is None else float(strength)),
                        ("dirichlet_projection", projection), ("_shape", tuple(shape))):
            object.__setattr__(self, name, v)
        for name, arr in (("_A", A), ("_T", T), ("_K", K), ("_B", B), ("_G", G), ("_log_ev", log_ev),
                          ("_floored", floored)):
            if arr is not None and arr.flags.writeable:
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        return self

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("PopulationBelief is immutable; touch() returns a new belief")

    @staticmethod
    def _check_projection(p: str) -> None:
        if p not in _PROJECTIONS:
            raise ValueError(f"dirichlet_projection={p!r} (use one of {_PROJECTIONS})")

    @staticmethod
    def _prior(table: MaterialTable, kappa0, strength):
        if table.is_mixture:
            raise ValueError(
                f"table {table.name!r} has mixture classes: the population model (Algorithm 1) takes one Gaussian "
                "per class (its Dirichlet cannot keep a class's component weights); use the region model")
        return table.nig_prior(kappa0, strength)

    @classmethod
    def from_vision(
        cls,
        table: MaterialTable,
        alpha: Any,
        kappa0: float | None = None,
        strength: float | None = None,
        *,
        dirichlet_projection: str = "mean",
    ) -> "PopulationBelief":
        """Prior ``Dir(alpha) prod NIG_i`` with NIG_i from the table (``tau=m``, ``kappa=kappa0``,
        ``beta=strength/2``, ``gamma=s^2(beta-1)``); ``alpha`` of shape ``(..., k)``, > 0.
        ``kappa0``/``strength`` ``None``: the table's (see :meth:`MaterialTable.nig_prior`).
        A table with mixture classes is refused (module docstring).

        ``dirichlet_projection``: ``"mean"`` (default, keeps E[w]) or ``"seed"`` (eq. 26).
        """
        cls._check_projection(dirichlet_projection)
        a = _nig.check_alpha(alpha, table.k)
        pr = cls._prior(table, kappa0, strength)
        A = _nig.to_internal(a)
        km = A.shape
        return cls._new(
            table, kappa0, strength, dirichlet_projection, a.shape[:-1], A,
            np.broadcast_to(pr.tau[:, None], km), np.broadcast_to(np.float64(pr.col(pr.kappa)), km),
            np.broadcast_to(np.float64(pr.col(pr.beta)), km), np.broadcast_to(pr.gamma[:, None], km),
            np.zeros(a.shape[:-1]),
        )

    @classmethod
    def from_state(
        cls,
        table: MaterialTable,
        alpha: Any,
        tau: Any,
        kappa: Any,
        beta: Any,
        gamma: Any,
        log_evidence: Any = 0.0,
        kappa0: float | None = None,
        strength: float | None = None,
        *,
        dirichlet_projection: str = "mean",
    ) -> "PopulationBelief":
        """Rebuild from stored arrays (``alpha, tau, kappa, beta, gamma`` broadcastable to ``(..., k)``)."""
        cls._check_projection(dirichlet_projection)
        a = _nig.check_alpha(alpha, table.k)
        cls._prior(table, kappa0, strength)
        out = []
        for name, v in (("tau", tau), ("kappa", kappa), ("beta", beta), ("gamma", gamma)):
            try:
                arr = np.broadcast_to(np.asarray(v, dtype=np.float64), a.shape)
            except ValueError:
                raise ValueError(f"{name} of shape {np.shape(v)} does not match alpha {a.shape}") from None
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite")
            out.append(_nig.to_internal(arr))
        t, kp, b, g = out
        if np.any(kp <= 0) or np.any(b <= 1) or np.any(g <= 0):
            raise ValueError("need kappa > 0, beta > 1 and gamma > 0")
        table.check_psi(t)  # tau: a class mean's location, inside the table's range
        _nig.check_range("kappa", kp, *_nig.STATE_KAPPA)
        _nig.check_range("beta", b, *_nig.STATE_BETA)
        _nig.check_range("gamma", g, *_nig.STATE_GAMMA)
        try:
            le = np.array(np.broadcast_to(np.asarray(log_evidence, dtype=np.float64), a.shape[:-1]))
        except ValueError:
            raise ValueError(f"log_evidence of shape {np.shape(log_evidence)} does not match the batch shape") from None
        return cls._new(table, kappa0, strength, dirichlet_projection, a.shape[:-1], _nig.to_internal(a), t, kp, b, g, le)

    # ------------------------------------------------------------------ state
    def _user(self, a_t):
        return _nig.to_user(np.broadcast_to(a_t, self._A.shape), self._shape)

    alpha = property(lambda self: self._user(self._A), doc="(..., k) Dirichlet parameters")
    tau = property(lambda self: self._user(self._T), doc="(..., k) NIG location of each class mean")
    kappa = property(lambda self: self._user(self._K), doc="(..., k) NIG pseudo-count of each class mean")
    beta = property(lambda self: self._user(self._B), doc="(..., k) InvGamma shape of each class variance")
    gamma = property(lambda self: self._user(self._G), doc="(..., k) InvGamma scale of each class variance")
    log_evidence = property(lambda self: self._log_ev, doc="(...) log predictive density of the last measurement")

    @property
    def kappa_floored(self) -> np.ndarray:
        if self._floored is None:
            return np.zeros(self._shape + (self.k,), dtype=bool)
        return _nig.to_user(self._floored, self._shape)

    @property
    def state(self) -> dict[str, np.ndarray]:
        return {"alpha": self.alpha, "tau": self.tau, "kappa": self.kappa, "beta": self.beta,
                "gamma": self.gamma, "log_evidence": self._log_ev}

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self._shape

    def __repr__(self) -> str:
        return self._repr(f"projection={self.dirichlet_projection!r}")

    def _same_prior(self, other: Any) -> bool:
        return (isinstance(other, PopulationBelief) and other.table == self.table and other.kappa0 == self.kappa0
                and other.strength == self.strength and other.dirichlet_projection == self.dirichlet_projection)

    def __getitem__(self, idx: Any) -> "PopulationBelief":
        """The sub-batch ``idx`` (numpy index over the batch axes)."""
        t = idx if isinstance(idx, tuple) else (idx,)
        if any(i is Ellipsis for i in t):
            raise IndexError("Ellipsis is not supported in belief indexing; index the batch axes explicitly")
        ci = t + (slice(None),)
        st = {k: np.array(v[ci]) for k, v in self.state.items() if k != "log_evidence"}
        le = np.array(self._log_ev[t])
        return self._new(self.table, self.kappa0, self.strength, self.dirichlet_projection, le.shape,
                         *(_nig.to_internal(st[k]) for k in ("alpha", "tau", "kappa", "beta", "gamma")), le)

    def put(self, idx: Any, other: "PopulationBelief") -> "PopulationBelief":
        """A copy with the sub-batch ``idx`` replaced by ``other``'s state."""
        if not self._same_prior(other):
            raise ValueError("put() needs a PopulationBelief with the same table, prior and projection")
        t = idx if isinstance(idx, tuple) else (idx,)
        ci = t + (slice(None),)
        names = ("alpha", "tau", "kappa", "beta", "gamma")
        mine, theirs = self.state, other.state
        arrs = [np.array(mine[n]) for n in names]
        le = np.array(self._log_ev)
        try:
            for a, n in zip(arrs, names):
                a[ci] = theirs[n]
            le[t] = other._log_ev
        except (ValueError, IndexError) as e:
            raise ValueError(f"put(): sub-batch of shape {other.batch_shape} does not fit index {idx!r}: {e}") from None
        return self._new(self.table, self.kappa0, self.strength, self.dirichlet_projection, self._shape,
                         *(_nig.to_internal(a) for a in arrs), le)

    # ------------------------------------------------------------------ update
    def touch(self, psi: Any, se: Any = 0.0) -> "PopulationBelief":
        """Algorithm 1 for one measurement ``psi`` (scalar or broadcast over the batch).

        ``se``: the measurement's standard error (>= 0, broadcast over the batch; the module
        docstring gives the model); 0 (default) is the noise-free update, bit for bit.
        ``ValueError`` naming the value for NaN, inf or out-of-range psi or a bad se; this belief is unchanged.
        """
        from .region import check_se

        x = np.ascontiguousarray(_nig.batch_psi(self.table.check_psi(psi), self._shape)).reshape(-1)
        e = _nig.batch_psi(check_se(se), self._shape).reshape(-1)
        k, m = self._A.shape
        w = None
        if np.any(e > 0):
            var = (self.table.std ** 2)[:, None]
            w = np.ascontiguousarray(var / (var + e * e))
        outs = [_aligned_rows(k, m) for _ in range(5)]
        le = np.empty(m)
        fl = np.empty((k, m), dtype=bool)
        seed = self.dirichlet_projection == "seed"
        ws = _Workspace(k, min(_BLOCK, m))
        with np.errstate(all="ignore"):  # a lost-precision result is refused below, whatever warned
            for s in range(0, m, _BLOCK):
                sl = slice(s, min(s + _BLOCK, m))
                _touch_block(*(a[:, sl] for a in (self._A, self._T, self._K, self._B, self._G)), x[sl], seed,
                             *(o[:, sl] for o in outs), le[sl], fl[:, sl], ws, None if w is None else w[:, sl])
            _check_touched(outs, le, x)
        return self._new(self.table, self.kappa0, self.strength, self.dirichlet_projection, self._shape, *outs,
                         le.reshape(self._shape), fl)

    def touch_many(self, psis: Any, ses: Any = None) -> "PopulationBelief":
        """Sequential measurements along the first axis of ``psis`` (standard errors ``ses``, default 0)."""
        b = self
        for p, e in _nig.touch_sequence(psis, ses):
            b = b.touch(p, e)
        return b

    # ------------------------------------------------------------------ queries
    def class_probs(self) -> np.ndarray:
        """Predictive class probabilities ``E[w] = alpha / alpha_0``, ``(..., k)``."""
        return _nig.to_user(self._A / np.sum(self._A, axis=0), self._shape)

    def nig_params(self):
        """Per-class ``(tau, kappa, beta, gamma)``, each ``(..., k)``."""
        return self.tau, self.kappa, self.beta, self.gamma

    def _mix(self):
        return (self.class_probs(), *self.nig_params())

    def mean(self) -> np.ndarray:
        """Predictive mean of the next measurement, ``(...)``."""
        w = self._A / np.sum(self._A, axis=0)
        return np.sum(w * self._T, axis=0).reshape(self._shape)

    def var(self) -> np.ndarray:
        """Predictive variance of the next measurement, ``(...)``."""
        return _nig.mix_var(*self._mix())

    def std(self) -> np.ndarray:
        return np.sqrt(self.var())

    def class_var(self) -> np.ndarray:
        """Posterior mean of each class's variance, ``E[sigma_i^2] = gamma/(beta-1)``, ``(..., k)``."""
        return self.gamma / (self.beta - 1.0)

    def logpdf(self, x: Any) -> np.ndarray:
        """Log predictive density of the next measurement at ``x`` (broadcast against the batch)."""
        w = self.class_probs()
        return _nig.mix_logpdf(x, np.log(w), *self.nig_params())

    def is_outlier(self, log_density_floor: float | None = None) -> np.ndarray:
        """Flag batch entries whose last measurement was unlikely under every class (see RegionBelief)."""
        from .region import _outlier_floor

        return self._log_ev < _outlier_floor(self.table, log_density_floor)


def _economize(coefs, bmin, nterms):
    """The odd series ``t (c0 + c1 t^2 + ...)``, ``t = 1/b``, cut to ``nterms`` terms for ``b >= bmin``
    by Chebyshev economisation: the polynomial in ``s = t^2`` on ``[0, 1/bmin^2]`` is written in
    Chebyshev polynomials and the high-order ones are dropped, which spreads their (small) weight
    over the kept coefficients instead of truncating the power series."""
    h = 1.0 / bmin**2
    half = np.polynomial.Polynomial([h / 2, h / 2])          # s = h (1 + y) / 2, y in [-1, 1]
    q = np.polynomial.Polynomial(coefs)(half)
    ch = np.polynomial.chebyshev.poly2cheb(q.coef)[:nterms]
    back = np.polynomial.Polynomial([-1.0, 2.0 / h])          # y = 2 s / h - 1
    return tuple(float(c) for c in np.polynomial.Polynomial(np.polynomial.chebyshev.cheb2poly(ch))(back).coef)


# Coefficients of ln Gamma(b + 1/2) - ln Gamma(b) - (1/2) ln b for b >= each bound, economised from
# the 7 terms of _nig._HALF_RATIO. Maximum absolute error measured on b in [bound, 1e12] against the
# 14-term series in long double: 1.7e-15 (3 terms, b >= 30), 6.2e-16 (4, b >= 14), 1.2e-16 (5, b >= 10),
# 1.5e-15 (6, b >= 8); below the 2e-15 that _nig.half_lgamma_ratio documents, with one or two terms
# (two numpy passes each) fewer than the truncated series needs for that accuracy.
_SERIES_TIERS = tuple((bound, _economize(_nig._HALF_RATIO, bound, n)) for bound, n in ((30.0, 3), (14.0, 4), (10.0, 5), (8.0, 6)))
_S_LO, _S_HI = 1e-200, 1e200
_sum0 = np.add.reduce  # np.sum's wrapper costs microseconds per call
_BLOCK = 8192  # voxels per block; measured best here (with aligned outputs too): 4096 pays more numpy call overhead, 16384 more cache misses


def _aligned(shape, align=64):
    n = int(np.prod(shape))
    buf = np.empty(n + align // 8)
    off = (-buf.ctypes.data % align) // 8
    return buf[off:off + n].reshape(shape)


def _aligned_rows(k, m):
    """An uninitialised ``(k, m)`` float64 array whose rows start on 64-byte boundaries, pages faulted in.

    numpy's large arrays start 16 bytes past a page boundary; a ufunc writing to such an
    array ran at half speed here (1.5-2x the time per element of the same op on an aligned
    output), and the touch writes five of them. Rows are padded to a multiple of 8 values
    when ``m`` is not one, so every block slice ``[:, s:s+b]`` (``s`` a multiple of 8) is aligned.
    """
    mp = -(-m // 8) * 8
    flat = _aligned((k * mp,))
    # fault the fresh pages in one sweep (one write per 4 KiB) rather than in the middle
    # of the blocks, where zeroing them evicts the block's temporaries from the caches
    flat[::512] = 0.0
    a = flat.reshape(k, mp)
    return a if mp == m else a[:, :m]


_STAGGER = 9  # cache lines between consecutive scratch matrices: their rows do not share 4 KiB offsets


class _Workspace:
    """Scratch buffers of one touch: 9 ``(k, block)`` matrices and 4 ``(block,)`` vectors, 64-byte aligned."""

    def __init__(self, k, b, nmat=9, nvec=4):
        step = k * b + _STAGGER * 8
        buf = _aligned((nmat * step,))
        self.mats = [buf[i * step:i * step + k * b].reshape(k, b) for i in range(nmat)]
        self.vecs = _aligned((nvec, b))


def _series_minus_half_log(beta, out, ib, ib2):
    """``ln Gamma(beta + 1/2) - ln Gamma(beta) - (1/2) ln beta`` into ``out`` (absolute error < 2e-15).

    The odd asymptotic series of ``_nig``, economised to as few terms as the block's smallest
    beta needs (``_SERIES_TIERS``), gammaln below beta = 8.
    """
    bmin = float(np.min(beta))
    if bmin >= 8.0:
        coefs = next(c for bound, c in _SERIES_TIERS if bmin >= bound)
        np.divide(1.0, beta, out=ib)
        np.square(ib, out=ib2)
        np.multiply(ib2, coefs[-1], out=out)
        for c in coefs[-2:0:-1]:
            out += c
            out *= ib2
        out += coefs[0]
        out *= ib
    else:
        _nig.half_lgamma_ratio(beta, out=out)
        np.log(beta, out=ib)
        ib *= 0.5
        out -= ib
    return out


def _log_weights(alpha, tau, kappa, beta, gamma, x, w=None):
    """Log of alpha_j t_j(x) (without -1/2 ln 2 pi), in the log domain (the rare fallback)."""
    q = kappa / (kappa + 1.0) if w is None else kappa * w / (kappa + w)
    z = x - tau
    return (_nig.half_lgamma_ratio(beta) + np.log(alpha) + 0.5 * np.log(q / gamma)
            - (beta + 0.5) * np.log1p(0.5 * q * z * z / gamma))


def _touch_block(alpha, tau, kappa, beta, gamma, x, seed, o_alpha, o_tau, o_kappa, o_beta, o_gamma, o_le, o_fl, ws,
                 w=None):
    """Algorithm 1 on a class-major (k, b) block; writes the outputs in place.

    ``w`` ``(k, b)``: the measurement-noise weights (module docstring), or ``None`` (noise-free:
    ``w = 1``, the same passes as before the weights existed).

    Performance notes (numpy passes over the block are the cost, about 75 of them for the
    mean projection; measured here, a pass whose output is a third array costs 2-3x an
    in-place one or one with a scalar operand, and any pass writing to an array that is not
    64-byte aligned about 2x, hence the aligned outputs and scratch; a division or sqrt
    costs ~3 in-place passes, log1p ~5):

    * the Student-t weights ``alpha_j t_j(psi)`` are built in the linear domain,
      ``alpha sqrt(q beta/gamma) exp(S(beta) - beta_u log1p(r - 1))`` with
      ``S = lnGamma(beta+1/2) - lnGamma(beta) - (1/2) ln beta`` (an odd series in 1/beta,
      economised), one sqrt instead of two logs; where their sum leaves [1e-200, 1e200]
      (possible underflow) those voxels are recomputed in the log domain with a max shift;
    * the mixture moments are written as ``old + c (new - old)``, which shares
      ``c (Pu - Pp)`` between ``E[1/sigma^2]`` and the kappa term;
    * ``beta' = 1 + 1/(x - 1)`` and ``gamma' = E[sigma^2]/(x - 1)``: one division for both;
    * ``kappa' = kappa(kappa+1) / (kappa(kappa+1) K + kappa + 1 - c)`` with ``K`` the spec's
      denominator less ``c/(kappa+1) + (1-c)/kappa`` (the floor compares the same scaled terms):
      one division instead of two;
    * ``sum_j c_j(1-c_j)`` and ``N`` of the mean projection come from one product each; the seed
      projection's denominator is ``num + (A + 2) c (1 - c)``;
    * the outputs ``gamma`` and ``kappa`` serve as scratch before their values are written, and
      operands are reused while they are still in cache (the order of the passes matters).
    """
    k, b = alpha.shape
    E, D, DD, R, U, XB, C, W, V = (w[:, :b] for w in ws.mats)
    a0, sv, v2, v3 = (w[:b] for w in ws.vecs)
    Z = o_gamma                           # scratch: g -> gamma_u -> E_u -> E[sigma^2] -> gamma'
    P = o_kappa                           # scratch: kappa (kappa + 1) -> kappa'
    # ---- responsibilities
    np.subtract(x, tau, out=Z)            # z = psi - tau
    np.add(kappa, 1.0 if w is None else w, out=E)  # kappa + w
    np.multiply(E, kappa, out=P)          # kappa (kappa + w)
    np.divide(1.0 if w is None else w, E, out=D)   # w/(kappa+w)
    np.multiply(Z, D, out=DD)             # d = tau_u - tau
    D *= kappa                            # q = kappa w/(kappa+w)
    Z *= DD
    Z *= kappa
    Z *= 0.5                              # g = gamma_u - gamma = kappa z^2 / (2(kappa+1))
    np.divide(1.0, gamma, out=R)
    np.multiply(Z, R, out=U)              # r - 1
    np.log1p(U, out=U)
    np.add(beta, 0.5, out=XB)             # beta_u
    U *= XB
    R *= beta                             # Pp = E[1/sigma^2] of the old NIG
    D *= R                                # q beta / gamma = 1 / scale^2
    _series_minus_half_log(beta, C, W, V)
    C -= U
    np.exp(C, out=C)
    np.sqrt(D, out=D)
    C *= D
    C *= alpha                            # alpha_j t_j(psi) sqrt(2 pi)
    _sum0(C, 0, None, sv)
    _sum0(alpha, 0, None, a0)
    lo, hi = np.minimum.reduce(sv), np.maximum.reduce(sv)
    safe = lo >= _S_LO and hi <= _S_HI   # False also for NaN
    if not safe:
        bad = np.nonzero(~((sv >= _S_LO) & (sv <= _S_HI)))[0]
        lt = _log_weights(alpha[:, bad], tau[:, bad], kappa[:, bad], beta[:, bad], gamma[:, bad], x[bad],
                          None if w is None else w[:, bad])
        ln_bad = _nig.lse0(lt, out_probs=True)
        sv[bad] = 1.0
    np.log(sv, out=o_le)
    np.divide(1.0, sv, out=v2)
    C *= v2                               # responsibilities c_j
    if not safe:
        o_le[bad] = ln_bad
        C[:, bad] = lt
    np.log(a0, out=v2)
    o_le -= v2
    o_le -= 0.5 * _nig.LOG_2PI
    np.subtract(1.0, C, out=V)
    if w is None:
        E -= C                            # kappa + 1 - c
    else:
        E -= C * w                        # kappa + w - c w
    V *= C                                # c (1 - c)
    # ---- Dirichlet
    if seed:
        np.add(a0, 1.0, out=v2)
        np.subtract(v2, alpha, out=W)     # u = A + 1 - alpha
        np.multiply(alpha, W, out=o_beta)
        np.subtract(a0, alpha, out=U)
        U -= alpha
        U *= C
        o_beta += U                       # num
        np.add(a0, 2.0, out=v2)
        np.multiply(V, v2, out=U)
        U += o_beta                       # den = num + (A + 2) c (1 - c)
        if np.min(U) > 0:
            o_beta /= U
        else:
            pos = U > 0
            np.divide(o_beta, U, out=o_beta, where=pos)
            np.copyto(o_beta, 1.0, where=~pos)
        np.add(alpha, C, out=o_alpha)
        o_alpha *= o_beta
    else:
        np.add(alpha, C, out=o_alpha)
        np.add(a0, 2.0, out=v2)
        np.subtract(v2, o_alpha, out=W)
        W -= C
        W *= alpha
        _sum0(W, 0, None, v3)             # N
        _sum0(V, 0, None, sv)
        sv *= v2
        sv += v3                          # N + (A + 2) sum c(1-c)
        if np.minimum.reduce(sv) > 0:
            v3 /= sv
        else:
            np.divide(v3, sv, out=v3, where=sv > 0)
            np.copyto(v3, 1.0, where=~(sv > 0))
        o_alpha *= v3
    # ---- NIG
    np.multiply(C, DD, out=o_tau)
    o_tau += tau                          # tau' = E[mu]
    Z += gamma                            # gamma_u
    XB /= Z                               # Pu
    np.subtract(XB, R, out=U)             # S = Pu - Pp
    np.multiply(C, U, out=W)              # c S
    R += W                                # E[1/sigma^2]
    XB -= W                               # (1-c) Pu + c Pp
    XB *= DD
    U *= o_tau
    U += U
    XB += U
    XB *= DD
    XB *= V                               # E[mu^2/sigma^2] - E[mu]^2 E[1/sigma^2] - (c/(kappa+1) + (1-c)/kappa)
    np.subtract(beta, 0.5, out=W)
    Z /= W                                # E[sigma^2] updated
    np.subtract(beta, 1.0, out=W)
    np.divide(gamma, W, out=W)            # E[sigma^2] old
    Z -= W
    Z *= C
    Z += W                                # E[sigma^2]
    R *= Z                                # x
    R -= 1.0
    np.divide(1.0, R, out=R)              # 1/(x - 1)
    np.add(R, 1.0, out=o_beta)            # beta' = 1 + 1/(x-1)
    Z *= R                                # gamma' = E[sigma^2]/(x-1)
    # ---- kappa
    XB *= P
    XB += E
    E *= 0.5
    np.less(XB, E, out=o_fl)
    np.maximum(XB, E, out=XB)
    P /= XB                               # kappa'


# ---------------------------------------------------------------------- exact
@dataclass(frozen=True)
class ExactPopulationPosterior:
    """Exact model-A posterior after ``n`` measurements: a mixture over all ``k^n`` assignments.

    Attributes:
        assignments: ``(M, n)`` class index of each measurement in each term.
        weights: ``(M,)`` posterior probability of each assignment (sums to 1).
        alpha: ``(M, k)`` Dirichlet parameters of each term (``alpha + counts``).
        tau, kappa, beta, gamma: ``(M, k)`` NIG parameters of each term.
        log_evidence: ``log p(psi_1:n)``.
    """

    assignments: np.ndarray
    weights: np.ndarray
    alpha: np.ndarray
    tau: np.ndarray
    kappa: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    log_evidence: float

    def _terms(self):
        w_term = self.alpha / self.alpha.sum(axis=1, keepdims=True)  # E[w | assignment]
        return self.weights[:, None] * w_term

    def class_probs(self) -> np.ndarray:
        """Exact predictive class probabilities ``E[w | psi_1:n]``, ``(k,)``."""
        return self._terms().sum(axis=0)

    def mean(self) -> float:
        """Exact predictive mean of the next measurement."""
        return float(np.sum(self._terms() * self.tau))

    def var(self) -> float:
        ww = self._terms()
        m = np.sum(ww * self.tau)
        return float(np.sum(ww * (_nig.t_var(self.kappa, self.beta, self.gamma) + (self.tau - m) ** 2)))

    def class_var(self) -> np.ndarray:
        """Exact posterior mean of each class's variance ``E[sigma_i^2]``, ``(k,)``."""
        return np.sum(self.weights[:, None] * self.gamma / (self.beta - 1.0), axis=0)

    def pdf(self, x: Any) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        lw = np.log(self._terms()).ravel()
        lp = _nig.t_logpdf(x[..., None, None], self.tau, self.kappa, self.beta, self.gamma).reshape(x.shape + (-1,))
        from scipy.special import logsumexp

        return np.exp(logsumexp(lp + lw, axis=-1))


def exact_population_posterior(
    table: MaterialTable,
    alpha: Any,
    psis: Sequence[float],
    kappa0: float | None = None,
    strength: float | None = None,
    ses: Sequence[float] | None = None,
) -> ExactPopulationPosterior:
    """Exact model-A posterior by enumerating the ``k^n`` assignments (``n <= 5``; one belief, ``alpha`` (k,)).

    Each assignment's weight is its Polya-urn prior probability times the sequential
    Student-t predictive densities of its measurements under conjugate NIG updates
    (precision-weighted ones for measurements with a standard error ``ses``, module docstring).
    """
    a = _nig.check_alpha(alpha, table.k)
    if a.ndim != 1:
        raise ValueError("exact_population_posterior takes one belief: alpha of shape (k,)")
    x = table.check_psi(psis).ravel()
    n, k = x.size, table.k
    if n > 5:
        raise ValueError(f"{n} measurements: enumeration of k^n assignments is limited to n <= 5")
    pr = PopulationBelief._prior(table, kappa0, strength)
    tau0, k0, b0, g0 = pr.tau, pr.kappa, pr.beta, pr.gamma
    se = np.zeros(n) if ses is None else np.broadcast_to(np.asarray(ses, dtype=np.float64), (n,))
    wts = table.std ** 2 / (table.std ** 2 + se[:, None] ** 2)  # (n, k)
    assign = np.array(list(itertools.product(range(k), repeat=n)), dtype=np.int64).reshape(-1, n)
    mm = assign.shape[0]
    tau = np.tile(tau0, (mm, 1))
    kap = np.tile(np.broadcast_to(k0, (k,)), (mm, 1))
    bet = np.tile(np.broadcast_to(b0, (k,)), (mm, 1))
    gam = np.tile(g0, (mm, 1))
    alp = np.tile(a, (mm, 1))
    logw = np.zeros(mm)
    rows = np.arange(mm)
    for t in range(n):
        j = assign[:, t]
        # Polya urn: p(class j next) = alpha_j / alpha_0 with the counts so far
        logw += np.log(alp[rows, j]) - np.log(alp.sum(axis=1))
        tj, kj, bj, gj = tau[rows, j], kap[rows, j], bet[rows, j], gam[rows, j]
        wj = wts[t, j]
        # predictive of a weighted observation: Student-t, scale^2 = gamma (kappa + w) / (beta kappa w)
        q = kj * wj / (kj + wj)
        z = x[t] - tj
        logw += (_nig.half_lgamma_ratio(bj) - 0.5 * (_nig.LOG_2PI + np.log(gj / q))
                 - (bj + 0.5) * np.log1p(0.5 * q * z * z / gj))
        tau[rows, j] = (kj * tj + wj * x[t]) / (kj + wj)
        gam[rows, j] = gj + kj * wj * (x[t] - tj) ** 2 / (2.0 * (kj + wj))
        kap[rows, j] = kj + wj
        bet[rows, j] = bj + 0.5
        alp[rows, j] += 1.0
    from scipy.special import logsumexp

    lz = float(logsumexp(logw))
    return ExactPopulationPosterior(assign, np.exp(logw - lz), alp, tau, kap, bet, gam, lz)
