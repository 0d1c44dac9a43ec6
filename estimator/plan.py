"""Where to touch next: the value of information of one touch for the ``E[psi] < threshold`` decision.

The user's decision at every surface voxel is ``E[psi] < threshold`` (e.g. "slippery: walk
statically"). With the voxel's belief its probability of being wrong is::

    err = P(psi >= T)  if E[psi] < T,   else  P(psi < T)

(:func:`decision_error`; ``P`` is the belief's predictive, :meth:`RegionBelief.prob_below`).
A touch of a candidate region ``r`` measures one ``psi`` and applies it to every voxel of
``r``. Before touching, ``psi`` is unknown; its distribution is the region's predictive, the
voxel-weighted mixture of its voxels' predictives (the predictive of a touch at a voxel drawn
from the region; each voxel's predictive is the mixture over classes of its posterior class
probability times the class's Student-t, ``RegionBelief.logpdf``). The expected error after
the touch is the integral over that predictive of the voxels' errors after ``touch(psi)``::

    gain_r = sum_{v in r} w_v err_v  -  int p_r(psi) sum_{v in r} w_v err_v(psi) dpsi
    p_r(psi) = sum_{v in r} w_v p_v(psi) / sum_{v in r} w_v

with ``w_v`` the number of map voxels each listed voxel stands for (1 when a region lists all
its voxels; ``n_r / n_sampled`` when it lists a sample). The integral is a sum over fixed
nodes (:func:`psi_nodes`: an even grid over the classes' plausible range, trapezoid weights,
renormalised per region so that the truncated tails do not count). Everything is one batched
``RegionBelief.touch`` over (nodes x listed voxels) and ``np.bincount`` sums per region: no
Python loop over voxels or regions.

Optionally (``class_weight`` > 0) a touch is also valued for what it tells about the class:
the expected reduction of the regions' class entropy ``H_v = -sum_c p_vc ln p_vc`` (nats per
voxel), integrated the same way, times ``class_weight`` (voxels per nat) is added to the gain.
The decision term stays the main one; the class term breaks ties toward touches that settle a
region's material (which the decision alone ignores once ``E[psi]`` is far from ``T``).

The gain is in voxels (expected number of wrong decisions removed). It may be slightly
negative: the rule ``E[psi] < T`` is not the Bayes rule for this 0-1 loss (that is
``P(psi < T) > 1/2``), so a touch can move a voxel's mean across ``T`` while its probability
stays on the other side.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["decision_error", "class_entropy", "psi_nodes", "TouchValue", "touch_value"]


def decision_error(prob_below: Any, mean: Any, threshold: float) -> np.ndarray:
    """Probability that the decision ``mean < threshold`` is wrong, given ``P(psi < threshold)``.

    Arrays broadcast; ``prob_below`` in [0, 1], ``mean`` in the property's unit."""
    p = np.asarray(prob_below, dtype=np.float64)
    return np.where(np.asarray(mean, dtype=np.float64) < threshold, 1.0 - p, p)


def class_entropy(class_probs: Any) -> np.ndarray:
    """Shannon entropy (nats) of each row of class probabilities ``(..., k)`` (0 ln 0 = 0)."""
    p = np.asarray(class_probs, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(p > 0, p * np.log(p), 0.0)
    return -t.sum(axis=-1)


def psi_nodes(table: Any, n: int = 48, width_sd: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature nodes and trapezoid weights for a measurement of ``table``'s property.

    ``n`` even nodes over ``[min_j(m_j - width_sd s_j), max_j(m_j + width_sd s_j)]`` (the table's
    class means ``m`` and sds ``s``), clipped to the table's valid range. With 48 nodes over the
    friction table (0 .. 1.28) the spacing is 0.027, 0.6 of the narrowest class sd (ice, 0.046):
    the trapezoid rule is then accurate to far below the decision's own uncertainty (see
    ``tests/estimator/test_plan.py``)."""
    if int(n) < 3:
        raise ValueError(f"n must be >= 3 quadrature nodes, got {n!r}")
    m = np.asarray(table.mean, dtype=np.float64)
    s = np.asarray(table.std, dtype=np.float64)
    lo_v, hi_v = table.valid_range
    lo = max(float(lo_v), float(np.min(m - width_sd * s)))
    hi = min(float(hi_v), float(np.max(m + width_sd * s)))
    if not hi > lo:
        raise ValueError(f"the table's plausible range [{lo:g}, {hi:g}] is empty")
    x = np.linspace(lo, hi, int(n))
    w = np.full(x.size, x[1] - x[0])
    w[[0, -1]] *= 0.5
    return x, w


@dataclass(frozen=True)
class TouchValue:
    """Per candidate region (arrays of shape (R,), in voxels): ``err_now`` the expected number of wrong
    decisions over the region now, ``err_after`` after one touch (expected over the measurement),
    ``gain = err_now - err_after``; ``n_voxels`` the voxels the region stands for (sum of weights);
    ``psi_mean`` the mean of the region's predictive of the measurement; ``class_gain`` the expected
    reduction of the region's class entropy (voxel-nats; zeros unless ``class_weight`` > 0), of which
    ``gain`` holds ``class_weight`` times."""

    gain: np.ndarray
    err_now: np.ndarray
    err_after: np.ndarray
    n_voxels: np.ndarray
    psi_mean: np.ndarray
    class_gain: np.ndarray | None = None


def touch_value(belief: Any, group: Any, threshold: float, n_groups: int, weight: Any = None, *,
                nodes: tuple[np.ndarray, np.ndarray] | None = None, class_weight: float = 0.0) -> TouchValue:
    """The value of one touch for each of ``n_groups`` candidate regions (module docstring).

    ``belief``: a ``RegionBelief`` of batch shape (S,): the listed voxels of all candidates,
    concatenated; ``group`` (S,) int: the candidate each listed voxel belongs to (0 ..
    n_groups-1; a voxel in two candidates is listed twice); ``weight`` (S,): map voxels each
    listed voxel stands for (default 1); ``nodes``: ``(x, w)`` from :func:`psi_nodes` (default
    48 over the belief's table); ``class_weight`` (voxels per nat, >= 0): the weight of the expected
    class-entropy reduction in the gain (0: the decision alone). Cost: one touch of S x len(x) beliefs.
    """
    cw = float(class_weight)
    if not (np.isfinite(cw) and cw >= 0):
        raise ValueError(f"class_weight must be a finite number >= 0, got {class_weight!r}")
    g = np.asarray(group, dtype=np.int64).reshape(-1)
    s = len(belief)
    if g.shape != (s,):
        raise ValueError(f"group must have one entry per listed voxel ({s}), got shape {np.shape(group)}")
    r = int(n_groups)
    if s and (g.min() < 0 or g.max() >= r):
        raise ValueError(f"group ids must be in [0, {r})")
    w = np.ones(s) if weight is None else np.asarray(weight, dtype=np.float64).reshape(-1)
    if w.shape != (s,) or not np.all(np.isfinite(w) & (w >= 0)):
        raise ValueError("weight must be one finite non-negative number per listed voxel")
    x, qw = nodes if nodes is not None else psi_nodes(belief.table)
    x = np.asarray(x, dtype=np.float64)
    qw = np.asarray(qw, dtype=np.float64)
    n_x = x.size
    err_now_v = decision_error(belief.prob_below(threshold), belief.mean(), threshold)
    err_now = np.bincount(g, weights=w * err_now_v, minlength=r)
    n_vox = np.bincount(g, weights=w, minlength=r)
    if s == 0:
        z = np.zeros(r)
        return TouchValue(z, z, z.copy(), n_vox, np.full(r, np.nan), z.copy())
    # every listed voxel touched with every node: batch (n_x * s,), node-major
    tiled = belief[np.tile(np.arange(s), n_x)]
    after = tiled.touch(np.repeat(x, s))
    dens = np.exp(after.log_evidence).reshape(n_x, s)  # p_v(x_i): the voxel's predictive before the touch
    err_after_v = decision_error(after.prob_below(threshold), after.mean(), threshold).reshape(n_x, s)
    cell = (np.arange(n_x)[:, None] * r + g[None, :]).reshape(-1)
    pred = np.bincount(cell, weights=(dens * w).reshape(-1), minlength=n_x * r).reshape(n_x, r)
    pred *= qw[:, None]
    tot = pred.sum(axis=0)
    q = np.divide(pred, tot, out=np.zeros_like(pred), where=tot > 0)  # the region's predictive on the nodes
    err_sum = np.bincount(cell, weights=(err_after_v * w).reshape(-1), minlength=n_x * r).reshape(n_x, r)
    err_after = np.where(tot > 0, np.sum(q * err_sum, axis=0), err_now)
    psi_mean = np.where(tot > 0, q.T @ x, np.nan)
    class_gain = np.zeros(r)
    if cw > 0:
        ent_now = np.bincount(g, weights=w * class_entropy(belief.class_probs()), minlength=r)
        ent_v = class_entropy(after.class_probs()).reshape(n_x, s)
        ent_sum = np.bincount(cell, weights=(ent_v * w).reshape(-1), minlength=n_x * r).reshape(n_x, r)
        class_gain = np.where(tot > 0, ent_now - np.sum(q * ent_sum, axis=0), 0.0)
    return TouchValue(gain=err_now - err_after + cw * class_gain, err_now=err_now, err_after=err_after,
                      n_voxels=n_vox, psi_mean=psi_mean, class_gain=class_gain)
