"""Model B: one material per region, exact Bayesian class and property posterior.

A region (a voxel, or a segment of the map) is made of ONE material ``z``; every touch
of it is an independent draw from that class's property distribution, whose mean and
variance are unknown with a Normal-Inverse-Gamma prior per class
(``tau = m``, ``kappa = kappa0``, ``beta = strength/2``, ``gamma = s^2 (beta - 1)``).

After touches ``psi_1..psi_n``::

    p(z = j | vision, psi_1:n)  ∝  prior_j(vision) * exp(L_j)
    L_j = log p(psi_1:n | z = j) = sum_t log t_j^{(t-1)}(psi_t)

where ``t_j^{(t-1)}`` is class j's Student-t predictive after its NIG has been updated with
the earlier touches. ``L_j`` is the NIG marginal likelihood, which depends on the touches
only through their count ``n``, mean and centred sum of squares ``m2``::

    L_j = lnΓ(β_n) - lnΓ(β_0) + β_0 ln γ_0j - β_n ln γ_nj + ½ ln(κ_0/κ_n) - (n/2) ln 2π
    κ_n = κ_0 + n,  β_n = β_0 + n/2,
    γ_nj = γ_0j + m2/2 + κ_0 n (mean - m_j)^2 / (2 κ_n)

so the belief stores those three numbers per region (updated with Welford's recurrence,
stable over any number of touches) and the vision evidence (Dirichlet ``alpha``), and
evaluates ``L`` in closed form: exact for any n, no accumulation of rounding, and touches
commute. Vision composes at any time: :meth:`RegionBelief.add_vision` changes the prior
factor only. With ``vision=None`` the prior is the seed's Dirichlet predictive
``alpha_j / alpha_0``; with a :class:`estimator.vision.VisionModel` it is the calibrated
likelihood of the label counts (issue 8).

**Mixture classes.** A class of a fitted table may be a mixture of up to three NIG components
(``MaterialTable.comp_*``). The model: a region is one surface, and one surface is ONE draw of a
component (a carpet patch is laid with its pile one way; a plank is varnished or it is not), so
all the touches of a region come from the same component, and::

    p(psi_1:n | z = j) = sum_c w_jc exp(L_jc),   p(c | z = j, psi_1:n) ∝ w_jc exp(L_jc)

with ``L_jc`` the closed form above for component ``c``: the same three statistics serve every
component, the answer stays exact and touches commute. (Drawing a component per touch instead
would make the class density a mixture per touch, and the evidence of n touches a sum over
``C^n`` assignments, for a model that says a surface changes under the finger.)

**Measurement noise.** A touch may carry the standard error ``se`` of its measurement:
``psi_t = x_t + e_t``, ``e_t ~ N(0, se_t^2)``, so ``psi_t | mu, sigma^2 ~ N(mu, sigma^2 + se_t^2)``,
which has no conjugate NIG form. The belief uses a documented approximation that keeps the
closed form: ``sigma^2 + se_t^2 ≈ sigma^2 / w_tc`` with ``w_tc = s_c^2 / (s_c^2 + se_t^2)``,
``s_c^2 = E[sigma^2]`` of component ``c``'s prior, i.e. a noisy touch is a precision-weighted
observation. It is exact where ``sigma^2 = s_c^2`` (the limit of a strong variance prior) and
its error grows with ``se^2 / (s^2 + se^2)`` times the prior's spread of ``sigma^2``; measured
against 2-D numerical integration of the exact model (tests/estimator/test_noise.py). The weighted
NIG marginal likelihood is the closed form above with ``n -> W = sum_t w_t`` in ``kappa_n`` and
the mean term, weighted mean and centred sum of squares, and ``+ 1/2 sum_t log w_t``; ``beta_n``
keeps the count ``n``. The weights depend on the component, so a belief with a noisy touch keeps
these four statistics per component; ``se = 0`` touches have ``w = 1`` and a belief that never
had a noisy touch runs the noise-free code, bit for bit.

All arrays are float64 with batch axes first (``(..., k)`` for per-class quantities);
nothing loops over voxels.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import special

from . import _nig
from .table import MaterialTable, NIGPrior

__all__ = ["RegionBelief"]


class RegionBelief(_nig.BatchedBelief):
    """Batched model-B belief. Immutable: :meth:`touch` and :meth:`add_vision` return new objects.

    Construct with :meth:`from_vision`, :meth:`from_counts` or :meth:`from_state`.

    Attributes (read-only arrays):
        alpha: ``(..., k)`` Dirichlet vision parameters (``1 + label counts`` in the seed).
        n_touches: ``(...)`` number of touches of each region.
        psi_mean: ``(...)`` mean of the touches (0 where none).
        psi_m2: ``(...)`` centred sum of squares of the touches.
        log_evidence: ``(...)`` log predictive density of the LAST touch under the belief
            before it (0 where no touch yet). Small values flag outliers, see :meth:`is_outlier`.
        prior: the :class:`~estimator.table.NIGPrior` of the table's components.
        kappa0, strength: as given (``None``: the table's, see ``MaterialTable.nig_prior``).
    """

    __slots__ = (
        "table", "kappa0", "strength", "vision", "prior", "_alpha", "_n", "_xbar", "_m2", "_log_ev", "_wst",
        "_b0lg", "_logprior", "_ell", "_lognorm",
    )

    # ------------------------------------------------------------ construction
    def __init__(self, *_a: Any, **_k: Any) -> None:
        raise TypeError("use RegionBelief.from_vision / from_counts / from_state")

    @classmethod
    def _new(cls, table, kappa0, strength, vision, alpha, n, xbar, m2, log_ev, wst=None, *, prior=None,
             logprior=None, ell=None, lognorm=None):
        self = object.__new__(cls)
        if prior is None:
            prior = table.nig_prior(kappa0, strength)
        object.__setattr__(self, "table", table)
        object.__setattr__(self, "kappa0", None if kappa0 is None else float(kappa0))
        object.__setattr__(self, "strength", None if strength is None else float(strength))
        object.__setattr__(self, "vision", vision)
        object.__setattr__(self, "prior", prior)
        for name, arr in (("_alpha", alpha), ("_n", n), ("_xbar", xbar), ("_m2", m2), ("_log_ev", log_ev)):
            if arr.flags.writeable:
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if wst is not None:
            for a in wst:
                if a.flags.writeable:
                    a.setflags(write=False)
        object.__setattr__(self, "_wst", wst)  # se-weighted (W, mean, m2, sum log w), each (K, m), or None
        object.__setattr__(self, "_b0lg", prior.beta * np.log(prior.gamma))
        object.__setattr__(self, "_logprior", logprior)  # (k, m) caches, see _lp_t / _ell_c
        object.__setattr__(self, "_ell", ell)
        object.__setattr__(self, "_lognorm", lognorm)
        return self

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("RegionBelief is immutable; touch()/add_vision() return new beliefs")

    def _like(self, alpha, n, xbar, m2, log_ev, wst, **kw) -> "RegionBelief":
        return self._new(self.table, self.kappa0, self.strength, self.vision, alpha, n, xbar, m2, log_ev, wst,
                         prior=self.prior, **kw)

    @classmethod
    def from_vision(
        cls,
        table: MaterialTable,
        alpha: Any,
        kappa0: float | None = None,
        strength: float | None = None,
        *,
        vision: Any = None,
    ) -> "RegionBelief":
        """Belief before any touch from Dirichlet vision parameters ``alpha`` of shape ``(..., k)``.

        Args:
            table: the class table (property mean and std per class, or per component).
            alpha: ``(..., k)`` finite, > 0; the seed's ``1 + label counts`` (soft labels allowed).
            kappa0: prior pseudo-count of the class mean; ``None`` (default): the table's, i.e.
                ``trust * n_c`` for a table fitted from ``n`` measurements and the seed's 1 otherwise
                (see :meth:`MaterialTable.nig_prior`); a number: that, for every class.
            strength: prior pseudo-count ``nu`` of the class variance, ``beta0 = nu/2``; ``None``
                (default): the table's, ``max(trust * n_c, 3)`` or the seed's C = 40.
            vision: ``None`` for the seed's Dirichlet predictive ``alpha/alpha_0``, or a
                :class:`~estimator.vision.VisionModel`, which reads ``alpha - vision.alpha_init``
                as label counts and applies its calibrated, correlation-discounted likelihood.
        """
        a = _nig.check_alpha(alpha, table.k)
        if vision is not None:
            vision.check_table(table)
            vision.check_alpha(a)
        shape = a.shape[:-1]
        z = np.zeros(shape)
        return cls._new(table, kappa0, strength, vision, a, z, z.copy(), z.copy(), z.copy())

    @classmethod
    def from_counts(
        cls,
        table: MaterialTable,
        counts: Any,
        kappa0: float | None = None,
        strength: float | None = None,
        *,
        prior_alpha: float = 1.0,
        vision: Any = None,
    ) -> "RegionBelief":
        """Belief from label counts ``(..., k)`` (>= 0): ``alpha = prior_alpha + counts``.

        Convenient for a region pooled from voxels: sum the voxels' ``alpha - 1``.
        """
        c = np.asarray(counts, dtype=np.float64)
        if c.ndim == 0 or c.shape[-1] != table.k:
            raise ValueError(f"counts has shape {c.shape}; its last axis must be the {table.k} classes")
        if not np.all(np.isfinite(c) & (c >= 0)):
            raise ValueError("counts must be finite and >= 0")
        return cls.from_vision(table, c + float(prior_alpha), kappa0, strength, vision=vision)

    @classmethod
    def from_state(
        cls,
        table: MaterialTable,
        alpha: Any,
        n_touches: Any,
        psi_mean: Any,
        psi_m2: Any,
        log_evidence: Any = 0.0,
        kappa0: float | None = None,
        strength: float | None = None,
        *,
        vision: Any = None,
        weighted: Any = None,
    ) -> "RegionBelief":
        """Rebuild a belief from stored state arrays (see :attr:`state`).

        ``weighted``: the se-weighted statistics of a belief that had noisy touches, a tuple
        ``(w_sum, w_mean, w_m2, w_logsum)`` of ``(..., K)`` arrays (``state["weighted"]``).
        """
        a = _nig.check_alpha(alpha, table.k)
        if vision is not None:
            vision.check_table(table)
            vision.check_alpha(a)
        shape = a.shape[:-1]
        out = []
        for name, v in (("n_touches", n_touches), ("psi_mean", psi_mean), ("psi_m2", psi_m2), ("log_evidence", log_evidence)):
            arr = np.asarray(v, dtype=np.float64)
            try:
                arr = np.array(np.broadcast_to(arr, shape))
            except ValueError:
                raise ValueError(f"{name} of shape {arr.shape} does not match the batch shape {shape}") from None
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite")
            out.append(arr)
        n, xbar, m2, le = out
        if np.any(n < 0) or np.any(m2 < 0):
            raise ValueError("n_touches and psi_m2 must be >= 0")
        _nig.check_range("n_touches", n, 0.0, _nig.COUNT_MAX)
        touched = n > 0
        if np.any(touched):
            table.check_psi(xbar[touched])  # the mean of touches lies in the range the touches do
        if np.any(xbar[~touched] != 0) or np.any(m2[n <= 1] != 0):
            raise ValueError("psi_mean must be 0 without touches and psi_m2 0 with at most one touch")
        span = min(table.valid_range[1], _nig.VALUE_MAX) - max(table.valid_range[0], -_nig.VALUE_MAX)
        if np.any(m2 > n * span * span):
            raise ValueError(f"psi_m2 exceeds n_touches * (the valid range's width)^2: not the sum of squared "
                             f"deviations of touches in the range")
        if not np.all(np.abs(le) <= 1e300):
            raise ValueError("log_evidence must be finite")
        wst = None
        if weighted is not None:
            K = table.n_components
            try:
                wst = tuple(_nig.to_internal(np.broadcast_to(np.asarray(w, dtype=np.float64), shape + (K,)))
                            for w in weighted)
            except ValueError:
                raise ValueError(f"weighted statistics must be 4 arrays of shape {shape + (K,)}") from None
            if len(wst) != 4 or not all(np.all(np.isfinite(w)) for w in wst):
                raise ValueError("weighted statistics must be 4 finite arrays (w_sum, w_mean, w_m2, w_logsum)")
        return cls._new(table, kappa0, strength, vision, a, n, xbar, m2, le, wst)

    # ------------------------------------------------------------------ state
    @property
    def alpha(self) -> np.ndarray:
        return self._alpha

    @property
    def n_touches(self) -> np.ndarray:
        return self._n

    @property
    def psi_mean(self) -> np.ndarray:
        return self._xbar

    @property
    def psi_m2(self) -> np.ndarray:
        return self._m2

    @property
    def log_evidence(self) -> np.ndarray:
        return self._log_ev

    @property
    def noisy(self) -> bool:
        """True once a touch with ``se > 0`` was applied (the belief keeps weighted statistics)."""
        return self._wst is not None

    @property
    def state(self) -> dict[str, Any]:
        """The arrays that define the belief (with the table and prior settings); see :meth:`from_state`.

        ``"weighted"`` (only after a noisy touch): ``(w_sum, w_mean, w_m2, w_logsum)``, each ``(..., K)``.
        """
        st: dict[str, Any] = {
            "alpha": self._alpha,
            "n_touches": self._n,
            "psi_mean": self._xbar,
            "psi_m2": self._m2,
            "log_evidence": self._log_ev,
        }
        if self._wst is not None:
            st["weighted"] = tuple(_nig.to_user(w, self.batch_shape) for w in self._wst)
        return st

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self._n.shape

    def __repr__(self) -> str:
        return self._repr(f"vision={'dirichlet' if self.vision is None else 'calibrated'}")

    def _same_prior(self, other: "RegionBelief") -> bool:
        return (
            other.table == self.table
            and other.kappa0 == self.kappa0
            and other.strength == self.strength
            and ((other.vision is None and self.vision is None)
                 or (other.vision is not None and other.vision == self.vision))
        )

    # ------------------------------------------------------------ sub-batches
    def __getitem__(self, idx: Any) -> "RegionBelief":
        """The sub-batch ``idx`` (basic or advanced numpy index over the batch axes)."""
        bidx = _batch_index(idx)
        n = np.array(self._n[bidx])
        wst = None
        if self._wst is not None:
            wst = tuple(_nig.to_internal(_nig.to_user(w, self.batch_shape)[bidx + (slice(None),)]) for w in self._wst)
        return self._like(
            np.array(self._alpha[bidx + (slice(None),)]), n,
            np.array(self._xbar[bidx]), np.array(self._m2[bidx]), np.array(self._log_ev[bidx]), wst,
        )

    def put(self, idx: Any, other: "RegionBelief") -> "RegionBelief":
        """A copy of this belief with the sub-batch ``idx`` replaced by ``other``'s state."""
        if not isinstance(other, RegionBelief) or not self._same_prior(other):
            raise ValueError("put() needs a RegionBelief with the same table, kappa0, strength and vision model")
        bidx = _batch_index(idx)
        arrs = [np.array(a) for a in (self._alpha, self._n, self._xbar, self._m2, self._log_ev)]
        wst = None
        if self._wst is not None or other._wst is not None:
            mine = [np.array(_nig.to_user(w, self.batch_shape)) for w in self._weighted_stats()]
            theirs = [_nig.to_user(w, other.batch_shape) for w in other._weighted_stats()]
        try:
            arrs[0][bidx + (slice(None),)] = other._alpha
            for a, b in zip(arrs[1:], (other._n, other._xbar, other._m2, other._log_ev)):
                a[bidx] = b
            if self._wst is not None or other._wst is not None:
                for a, b in zip(mine, theirs):
                    a[bidx + (slice(None),)] = b
                wst = tuple(_nig.to_internal(a) for a in mine)
        except (ValueError, IndexError) as e:
            raise ValueError(f"put(): sub-batch of shape {other.batch_shape} does not fit index {idx!r}: {e}") from None
        return self._like(*arrs, wst)

    # ------------------------------------------------------------ evidence
    # Internals are class-major, (k, m) with m = prod(batch_shape): reductions over the
    # classes are then row operations, ~10x faster than over a short last axis.
    def _lp_t(self) -> np.ndarray:
        """Unnormalised log prior class weights from vision, class-major ``(k, m)``."""
        lp = self._logprior
        if lp is None:
            if self.vision is None:
                lp = np.log(_nig.to_internal(self._alpha))
            else:
                lp = _nig.to_internal(self.vision.log_weights(self._alpha))
            lp.setflags(write=False)
            object.__setattr__(self, "_logprior", lp)
        return lp

    def _weighted_stats(self):
        """``(W, mean, m2, sum log w)``, each ``(K, m)``: the stored ones, or the noise-free statistics."""
        if self._wst is not None:
            return self._wst
        K = self.prior.K
        n, xbar, m2 = (np.broadcast_to(a.reshape(1, -1), (K, a.size)) for a in (self._n, self._xbar, self._m2))
        return n, xbar, m2, np.zeros((K, n.shape[1]))

    def _ell_block(self, out, n, xbar, m2, W=None, slw=None):
        """Component-dependent part of L for a block, written into ``out`` (K, b).

        ``W``/``slw`` (weighted statistics, (K, b), with ``xbar``/``m2`` (K, b) too): after noisy
        touches; ``None``: noise-free statistics (b,), shared by every component.
        """
        pr = self.prior
        k0, b0 = pr.col(pr.kappa), pr.col(pr.beta)
        wn = n if W is None else W
        kn = k0 + wn
        h = (0.5 * k0) * wn / kn
        np.subtract(xbar, pr.tau[:, None], out=out)
        out *= out
        out *= h
        out += 0.5 * m2
        out += pr.gamma[:, None]
        np.log(out, out=out)
        out *= -(b0 + 0.5 * n)
        out += self._b0lg[:, None]
        if W is not None:
            out += 0.5 * (np.log(k0 / kn) + slw)
        if not pr.uniform:
            out += special.gammaln(b0 + 0.5 * n) - special.gammaln(b0)
            if W is None:
                out += 0.5 * np.log(k0 / kn)
        return out

    def _const(self, n, noisy):
        """Component-independent part of L, ``(m,)``."""
        pr = self.prior
        if not pr.uniform:
            return -(0.5 * _nig.LOG_2PI) * n
        k0, b0 = pr.kappa, pr.beta
        if noisy:
            return special.gammaln(b0 + 0.5 * n) - special.gammaln(b0) - (0.5 * _nig.LOG_2PI) * n
        return special.gammaln(b0 + 0.5 * n) - special.gammaln(b0) + 0.5 * np.log(k0 / (k0 + n)) - (0.5 * _nig.LOG_2PI) * n

    def _classes(self, ellc):
        """Class log-likelihoods ``(k, b)`` from component ones ``(K, b)``: ``logsumexp_c (log w_c + L_c)``."""
        pr = self.prior
        if not pr.grouped:
            return ellc
        lw = ellc + pr.logw[:, None]
        out = np.empty((pr.k, ellc.shape[1]))
        for j in range(pr.k):  # a loop over classes, not voxels
            rows = lw[pr.cls == j]
            if rows.shape[0] == 1:
                out[j] = rows[0]
            else:
                mx = np.max(rows, axis=0)
                safe = np.where(np.isfinite(mx), mx, 0.0)
                out[j] = np.log(np.sum(np.exp(rows - safe), axis=0)) + safe
        return out

    def _compute(self, n, xbar, m2, lp, wst=None):
        """``(ell (k, m), c (m,), log_norm (m,), ellc (K, m) or None)`` for flat state arrays, in blocks."""
        m = n.shape[0]
        K = self.prior.K
        grouped = self.prior.grouped
        ellc = np.empty((K, m))
        ell = ellc if not grouped else np.empty((self.k, m))
        ln = np.empty(m)
        for s in range(0, m, _nig.CHUNK):
            sl = slice(s, min(s + _nig.CHUNK, m))
            if wst is None:
                e = self._ell_block(ellc[:, sl], n[sl], xbar[sl], m2[sl])
            else:
                W, xw, sw, slw = (a[:, sl] for a in wst)
                e = self._ell_block(ellc[:, sl], n[sl], xw, sw, W, slw)
            if grouped:
                e = ell[:, sl] = self._classes(e)
            ln[sl] = _nig.lse0(e + lp[:, sl])
        c = self._const(n, wst is not None)
        ln += c
        return ell, c, ln, (ellc if grouped else None)

    def _ell_c(self):
        if self._ell is None:
            ell, c, ln, ellc = self._compute(self._n.reshape(-1), self._xbar.reshape(-1), self._m2.reshape(-1),
                                             self._lp_t(), self._wst)
            ell.setflags(write=False)
            object.__setattr__(self, "_ell", (ell, c, ellc))
            if self._lognorm is None:
                object.__setattr__(self, "_lognorm", ln)
        return self._ell

    @property
    def touch_loglik(self) -> np.ndarray:
        """``L_j = log p(touches | z = j)``, ``(..., k)`` (0 where no touch yet)."""
        ell, c, _ = self._ell_c()
        return _nig.to_user(ell + c, self.batch_shape)

    def _log_norm(self) -> np.ndarray:
        """``log sum_j prior_j exp(L_j)`` with the unnormalised prior, flat ``(m,)``."""
        if self._lognorm is None:
            ell, c, _ = self._ell_c()
            if self._lognorm is None:  # _ell came from add_vision: prior changed
                lw = ell + self._lp_t()
                object.__setattr__(self, "_lognorm", _nig.lse0(lw) + c)
        return self._lognorm

    # ------------------------------------------------------------ updates
    def touch(self, psi: Any, se: Any = 0.0) -> "RegionBelief":
        """The belief after one touch measuring ``psi`` (scalar or broadcast over the batch).

        ``se``: the measurement's standard error (same unit as ``psi``, >= 0, scalar or broadcast
        over the batch): ``psi = x + e``, ``e ~ N(0, se^2)`` independent of the surface's
        property draw ``x`` (see the module docstring for the approximation used). ``se = 0``
        (the default) is a noise-free touch, computed exactly as without the argument.

        Raises ``ValueError`` (naming the value) for NaN, inf or a value outside the
        table's valid range, or a negative or non-finite ``se``; this belief is never modified.
        """
        psi = _nig.batch_psi(self.table.check_psi(psi), self.batch_shape).reshape(-1)
        se = _nig.batch_psi(check_se(se), self.batch_shape).reshape(-1)
        lz0 = self._log_norm()
        n = self._n.reshape(-1)
        xbar = self._xbar.reshape(-1)
        n1 = n + 1.0
        d = psi - xbar
        xbar1 = xbar + d / n1
        m2_1 = self._m2.reshape(-1) + d * (psi - xbar1)
        wst = None
        if self._wst is not None or np.any(se > 0):
            W, xw, sw, slw = self._weighted_stats()
            var = self.prior.var[:, None]
            w = var / (var + se * se)  # exactly 1 where se = 0
            W1 = W + w
            dw = psi - xw
            xw1 = xw + w * dw / W1
            wst = (W1, xw1, sw + w * dw * (psi - xw1), slw + np.log(w))
        ell, c, lz1, ellc = self._compute(n1, xbar1, m2_1, self._lp_t(), wst)
        ell.setflags(write=False)
        shape = self.batch_shape
        return self._like(
            self._alpha, n1.reshape(shape), xbar1.reshape(shape), m2_1.reshape(shape), (lz1 - lz0).reshape(shape), wst,
            logprior=self._logprior, ell=(ell, c, ellc), lognorm=lz1,
        )

    def touch_many(self, psis: Any, ses: Any = None) -> "RegionBelief":
        """Sequential touches ``psis[0], psis[1], ...`` (first axis), each broadcast over the batch;
        ``ses``: their standard errors (same first axis, or a scalar), default 0."""
        b = self
        for p, e in _nig.touch_sequence(psis, ses):
            b = b.touch(p, e)
        return b

    def add_vision(self, alpha_increment: Any) -> "RegionBelief":
        """Compose later camera evidence: ``alpha + alpha_increment`` (>= 0, broadcast), touches kept."""
        inc = np.asarray(alpha_increment, dtype=np.float64)
        try:
            inc = np.broadcast_to(inc, self._alpha.shape)
        except ValueError:
            raise ValueError(f"alpha_increment of shape {np.shape(alpha_increment)} does not broadcast to {self._alpha.shape}") from None
        if not np.all(np.isfinite(inc) & (inc >= 0)):
            raise ValueError("alpha_increment must be finite and >= 0")
        a = self._alpha + inc
        _nig.check_range("alpha + alpha_increment", a, _nig.ALPHA_MIN, _nig.ALPHA_MAX)
        if self.vision is not None:
            self.vision.check_alpha(a)
        return self._like(a, self._n, self._xbar, self._m2, self._log_ev, self._wst, ell=self._ell)

    def _probs_t(self) -> np.ndarray:
        """Posterior class probabilities, class-major ``(k, m)``."""
        ell, _, _ = self._ell_c()
        lw = ell + self._lp_t()
        _nig.lse0(lw, out_probs=True)
        return lw

    # ------------------------------------------------------------ queries
    def log_class_probs(self) -> np.ndarray:
        """``log p(z = j | vision, touches)``, ``(..., k)``."""
        ell, _, _ = self._ell_c()
        lw = ell + self._lp_t()
        ln = _nig.lse0(np.array(lw))
        lw -= ln
        return _nig.to_user(lw, self.batch_shape)

    def class_probs(self) -> np.ndarray:
        """``p(z = j | vision, touches)``, ``(..., k)``, each row sums to 1."""
        return _nig.to_user(self._probs_t(), self.batch_shape)

    def prior_class_probs(self) -> np.ndarray:
        """Class probabilities from vision alone (before the touches), ``(..., k)``."""
        lw = np.array(self._lp_t())
        _nig.lse0(lw, out_probs=True)
        return _nig.to_user(lw, self.batch_shape)

    def component_probs(self) -> np.ndarray:
        """``p(c | z = class of c, touches)``: each component's posterior weight within its class,
        ``(..., K)`` in the table's component order (all 1 for a Gaussian table). Closed form:
        ``w_c exp(L_c) / sum_{c' in class} w_c' exp(L_c')``."""
        pr = self.prior
        ell, _, ellc = self._ell_c()
        if ellc is None:
            return np.ones(self.batch_shape + (pr.K,))
        lw = ellc + pr.logw[:, None] - ell[pr.cls]
        return _nig.to_user(np.exp(lw), self.batch_shape)

    def _log_joint_t(self) -> np.ndarray:
        """``log p(z = class(c), c | .)``, ``(K, m)`` (``(k, m)`` class probabilities for a Gaussian table)."""
        ell, _, ellc = self._ell_c()
        lw = ell + self._lp_t()
        lw = lw - _nig.lse0(np.array(lw))
        if ellc is None:
            return lw
        pr = self.prior
        return lw[pr.cls] + ellc + pr.logw[:, None] - ell[pr.cls]

    def nig_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-component posterior NIG ``(tau, kappa, beta, gamma)``, each broadcastable to ``(..., K)``
        (``K = k`` for a Gaussian table: one per class).

        After noisy touches these are the posteriors of the precision-weighted model (module docstring).
        """
        pr = self.prior
        k0 = pr.kappa
        if self._wst is None:
            n = self._n[..., None]
            kn = k0 + n
            tau = (k0 * pr.tau + n * self._xbar[..., None]) / kn
            e = self._xbar[..., None] - pr.tau
            gamma = pr.gamma + 0.5 * self._m2[..., None] + (0.5 * k0) * n / kn * e * e
            return tau, kn, pr.beta + 0.5 * n, gamma
        W, xw, sw, _ = (_nig.to_user(a, self.batch_shape) for a in self._wst)
        kn = k0 + W
        tau = (k0 * pr.tau + W * xw) / kn
        e = xw - pr.tau
        gamma = pr.gamma + 0.5 * sw + (0.5 * k0) * W / kn * e * e
        return tau, kn, pr.beta + 0.5 * self._n[..., None], gamma

    def _mix(self):
        tau, kappa, beta, gamma = self.nig_params()
        if self.prior.grouped:
            w = _nig.to_user(np.exp(self._log_joint_t()), self.batch_shape)
        else:
            w = self.class_probs()
        return w, tau, kappa, beta, gamma

    def mean(self) -> np.ndarray:
        """Posterior predictive mean of the property, ``(...)``, in the table's unit."""
        w, tau, *_ = self._mix()
        return _nig.mix_mean(w, tau)

    def var(self) -> np.ndarray:
        """Posterior predictive variance of the property (of a new noise-free touch), ``(...)``."""
        return _nig.mix_var(*self._mix())

    def std(self) -> np.ndarray:
        return np.sqrt(self.var())

    def logpdf(self, x: Any) -> np.ndarray:
        """Log predictive density of a new (noise-free) touch at ``x`` (broadcast against the batch shape)."""
        w, tau, kappa, beta, gamma = self._mix()
        lw = (_nig.to_user(self._log_joint_t(), self.batch_shape) if self.prior.grouped
              else self.log_class_probs())
        return _nig.mix_logpdf(x, lw, tau, kappa, beta, gamma)

    def map_class(self) -> np.ndarray:
        """Index of the most probable class, ``(...)``."""
        return np.argmax(self.log_class_probs(), axis=-1)

    def is_outlier(self, log_density_floor: float | None = None) -> np.ndarray:
        """Flag regions whose last touch was unlikely under every class.

        Default floor: the log density every class's Gaussian gives 5 sd from its mean
        (the smallest over classes), i.e. a touch is flagged when its predictive density
        is below what any class would give a 5-sigma value.
        """
        return (self._n > 0) & (self._log_ev < _outlier_floor(self.table, log_density_floor))


def check_se(se: Any) -> np.ndarray:
    """``se`` as a float64 array, or ``ValueError``: a standard error must be finite and >= 0."""
    try:
        a = np.asarray(se, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"se={se!r} is not a number") from None
    bad = ~np.isfinite(a) | (a < 0) | (a > _nig.SE_MAX)
    if np.any(bad):
        v = float(a[bad].ravel()[0]) if a.ndim else float(a)
        raise ValueError(f"se={v!r}: a measurement's standard error must be finite and in [0, {_nig.SE_MAX:g}]")
    return a


def _outlier_floor(table: MaterialTable, floor: float | None) -> float:
    if floor is not None:
        return float(floor)
    sd = table.std if table.comp_std is None else np.minimum(np.min(table.std), table.comp_std)
    return float(np.min(-np.log(sd * math.sqrt(2 * math.pi)) - 12.5))


def _batch_index(idx: Any) -> tuple:
    t = idx if isinstance(idx, tuple) else (idx,)
    if any(i is Ellipsis for i in t):
        raise IndexError("Ellipsis is not supported in belief indexing; index the batch axes explicitly")
    return t
