"""Where to touch next on a map: candidate touches, their regions and their value (``feelit plan``).

A candidate is a target point on the surface (where the drag starts), the region a touch there
updates (:meth:`SemanticMap.select_segment`: the map's own segment of class, colour, normal and
connectedness, cut to ``RegionConfig.radius_m``) and the value of one touch for the decision
``E[psi] < threshold`` over that region (:func:`estimator.plan.touch_value`). Candidates:

1. the surface is cut into the map's segments (:meth:`SemanticMap.segment_labels`);
2. each segment of at least ``RegionConfig.min_voxels`` voxels is tiled with cells of
   ``PlanConfig.spacing_m``; a cell at least ``min_cell_fill`` full (not a segment's ragged
   edge) offers its voxel nearest the cell's mean as the drag's middle;
3. kept only when tool-facing (the cell's mean TSDF normal within ``max_tilt_deg`` of +z), when
   the whole drag (``drag_m`` from the target point) stays on the segment, and when the caller's
   ``valid(point, normal)`` accepts it (workspace and reach: ``ProbeConfig.validate`` in
   ``feelit plan``);
4. the gain of a touch is at most the expected wrong decisions now over its region, so only the
   ``max_candidates`` with the highest such bound (at most ``per_segment`` a segment) are valued (their regions listed with at most
   ``max_listed_voxels`` evenly spaced voxels, each weighted by the voxels it stands for).

The map must use the region model (model B): the plan touches its ``RegionBelief``.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from .base import Region
from .select import RegionConfig, describe_region, region_classes, segment_labels, select_segment, surface_colours, surface_normals

log = logging.getLogger(__name__)

__all__ = ["PlanConfig", "Candidate", "Plan", "plan_touches"]


@dataclass(frozen=True)
class PlanConfig:
    """Candidate generation and valuation settings (lengths in m, angles in degrees).

    ``max_tilt_deg``: a candidate's surface normal within this of +z (the probe presses along
    -z of the base); ``spacing_m``: candidate cell size; ``min_cell_fill``: a cell must hold at
    least this fraction of a flat cell's voxels; ``drag_m``: the drag's displacement from the
    target point (base frame; the probe config's direction times its length); ``max_candidates``:
    candidates valued (by the highest bound first), at most ``per_segment`` on one segment;
    ``max_listed_voxels``: voxels listed per
    region; ``n_nodes``: quadrature nodes of the measurement (:func:`estimator.plan.psi_nodes`);
    ``class_weight``: voxels of gain per nat of expected class-entropy reduction
    (:func:`estimator.plan.touch_value`; 0: the decision alone). The default 0.5 lets the
    decision lead while its gains are large (a wrong-decision patch is worth about 300 voxels,
    a 600-voxel patch split 50/50 between two classes 0.5 x 600 x 0.69 = 208) and spends the
    touches the decision no longer needs on the classes: on the demo scenes (seeds 0-4,
    ``bench/bench_plan.py``) it leaves decision accuracy where 0 leaves it (0.971 at K = 3, 6,
    9) and raises class accuracy at K = 6 from 0.800 to 0.846; 0.25 gave 0.829, 2 the same 0.846.
    """

    max_tilt_deg: float = 10.0
    spacing_m: float = 0.05
    min_cell_fill: float = 0.6
    drag_m: tuple[float, float, float] = (0.03, 0.0, 0.0)
    max_candidates: int = 48
    per_segment: int = 4
    max_listed_voxels: int = 192
    n_nodes: int = 48
    class_weight: float = 0.5

    def __post_init__(self) -> None:
        cw = float(self.class_weight)
        if not (math.isfinite(cw) and cw >= 0):
            raise ValueError(f"plan class_weight must be a finite number >= 0, got {self.class_weight!r}")
        for name in ("max_tilt_deg", "spacing_m", "min_cell_fill"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"plan {name} must be positive, got {getattr(self, name)!r}")
        if self.max_tilt_deg > 90:
            raise ValueError(f"plan max_tilt_deg must be <= 90, got {self.max_tilt_deg!r}")
        d = np.asarray(self.drag_m, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)):
            raise ValueError(f"plan drag_m must be 3 finite numbers (m), got {self.drag_m!r}")
        for name in ("max_candidates", "per_segment", "max_listed_voxels", "n_nodes"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < (3 if name == "n_nodes" else 1):
                raise ValueError(f"plan {name} must be a positive integer, got {v!r}")


@dataclass(frozen=True)
class Candidate:
    """One valued touch: the target ``point_m`` (drag start, base frame, m), its unit ``normal``,
    the segment and its class, the ``region`` a touch there updates, and the value
    (:class:`estimator.plan.TouchValue` entries, in voxels): ``gain``, ``err_now``, ``err_after``;
    ``class_gain``: the expected class-entropy reduction over the region (voxel-nats; ``gain``
    holds ``class_weight`` times it); ``prob_below``: the region's mean ``P(psi < threshold)`` now; ``psi_mean``: the expected
    measurement."""

    point_m: tuple[float, float, float]
    normal: tuple[float, float, float]
    segment: int
    class_name: str
    region: Region
    gain: float
    err_now: float
    err_after: float
    prob_below: float
    psi_mean: float
    class_gain: float = 0.0

    def describe(self) -> str:
        """The region in one line (:func:`estimator.map.select.describe_region`)."""
        return describe_region(self.region, self.point_m)


@dataclass(frozen=True)
class Plan:
    """Candidates by decreasing gain, and the surface's expected wrong decisions now.

    ``err_total``: sum over the surface voxels of the probability that ``E[psi] < threshold`` is
    wrong; ``n_surface``: surface voxels; ``rejected``: candidate cells left out, by reason;
    ``labels``: the surface voxels' segment labels the regions were cut from."""

    candidates: list[Candidate]
    threshold: float
    err_total: float
    n_surface: int
    labels: np.ndarray = field(repr=False)
    rejected: dict[str, int] = field(default_factory=dict)
    #: (P, 3) target points of every candidate that passed the filters (valued or not), e.g. for a random choice
    pool_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    def best(self, n: int, max_overlap: float = 0.5) -> list[Candidate]:
        """Up to ``n`` candidates, best first, skipping one whose region shares more than
        ``max_overlap`` of the smaller region with a better one already taken (the gains of
        overlapping touches do not add; re-planning after each touch is the exact way)."""
        out: list[Candidate] = []
        for c in self.candidates:
            if len(out) >= n:
                break
            ck = c.region.sorted_keys()
            if all(np.intersect1d(ck, o.region.sorted_keys(), assume_unique=True).size
                   <= max_overlap * min(ck.size, len(o.region)) for o in out):
                out.append(c)
        return out


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unique rows, inverse) of a 2-D numeric array, by ``np.lexsort`` over its columns (faster than
    ``np.unique(axis=0)``, which sorts a structured view element by element)."""
    if a.shape[0] == 0:
        return a[:0], np.zeros(0, dtype=np.int64)
    o = np.lexsort(a.T[::-1])
    s = a[o]
    new = np.ones(s.shape[0], dtype=bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    ids = np.cumsum(new) - 1
    inv = np.empty(a.shape[0], dtype=np.int64)
    inv[o] = ids
    return s[new], inv


def _group_first(keys: np.ndarray, order_by: np.ndarray) -> np.ndarray:
    """Index of the element with the least ``order_by`` in each group of ``keys`` (group ids 0..G-1)."""
    o = np.lexsort((order_by, keys))
    ks = keys[o]
    first = np.ones(ks.size, dtype=bool)
    first[1:] = ks[1:] != ks[:-1]
    return o[first]


def plan_touches(smap: Any, threshold: float, *, region: RegionConfig | None = None,
                 config: PlanConfig | None = None,
                 valid: Callable[[Sequence[float], Sequence[float]], bool] | None = None) -> Plan:
    """Value every candidate touch of ``smap`` (a :class:`SemanticMap`, region model) for the decision
    ``E[psi] < threshold``; see the module docstring. ``valid(point_m, normal)``: False (or a
    ``ValueError``) rejects a target (e.g. outside the workspace)."""
    from estimator.plan import class_entropy, decision_error, psi_nodes, touch_value

    rc = region or RegionConfig()
    pc = config or PlanConfig()
    if getattr(smap, "model", "region") != "region":
        raise ValueError("planning needs a map with the region model (model B); this one uses "
                         f"{smap.model!r}")
    thr = float(threshold)
    if not math.isfinite(thr):
        raise ValueError(f"threshold must be finite, got {threshold!r}")
    snap = smap.surface_snapshot()
    vox = snap["vox"]
    n = vox.shape[0]
    if n == 0:
        raise ValueError("the map has no surface voxels: nothing to plan")
    vs = smap.config.voxel_size_m
    pts = vox.astype(np.float64) * vs
    # voxels with the same label counts and touch history have the same belief: each state is queried once
    counts, observed = smap.counts_of_voxels(vox)
    hist = smap.voxel_histories(vox)
    ustate, inv = _unique_rows(np.concatenate([hist[:, None].astype(np.float64), observed[:, None], counts], axis=1))
    uq = smap.belief_model.answer(ustate[:, 2:], ustate[:, 1] > 0, ustate[:, 0].astype(np.int64), smap.history, thr)
    argmax, mean_v, pb_v = uq.argmax[inv], uq.mean[inv], uq.prob_below[inv]
    err_v = decision_error(pb_v, mean_v, thr)
    # what a touch can at most remove from a voxel: its decision error, plus its weighted class entropy
    gain_v = err_v + pc.class_weight * class_entropy(uq.class_probs)[inv] if pc.class_weight > 0 else err_v
    normals = surface_normals(smap)
    labels = segment_labels(vox, region_classes(rc, counts, lambda: argmax),
                            surface_colours(smap) if rc.colour_tol is not None else None,
                            normals if rc.normal_tol_deg is not None else None, rc)
    rejected = {"small segment": 0, "segment edge": 0, "tilted": 0, "drag leaves the segment": 0, "not valid": 0}
    plan = Plan([], thr, float(err_v.sum()), n, labels, rejected)
    sizes = np.bincount(labels)
    ok = sizes[labels] >= rc.min_voxels
    # ---------------------------------------------------------------- candidate cells
    cell3 = np.floor(pts / pc.spacing_m).astype(np.int64)
    key = np.stack([labels, *cell3.T], axis=1)
    _, cell = _unique_rows(key)
    n_cell = int(cell.max()) + 1
    count = np.bincount(cell, minlength=n_cell)
    mean = np.stack([np.bincount(cell, weights=pts[:, a], minlength=n_cell) for a in range(3)], axis=1) / count[:, None]
    known = np.isfinite(normals[:, 0])
    nz = np.where(known[:, None], normals, 0.0)
    nsum = np.stack([np.bincount(cell, weights=nz[:, a], minlength=n_cell) for a in range(3)], axis=1)
    nnorm = np.linalg.norm(nsum, axis=1)
    cnormal = np.divide(nsum, nnorm[:, None], out=np.tile([0.0, 0.0, 1.0], (n_cell, 1)), where=nnorm[:, None] > 0)
    centre = _group_first(cell, np.linalg.norm(pts - mean[cell], axis=1))  # voxel nearest each cell's mean
    c_lab = labels[centre]
    full = (pc.spacing_m / vs) ** 2
    keep = ok[centre]
    rejected["small segment"] = int(np.sum(~keep))
    edge = keep & (count < pc.min_cell_fill * full)
    rejected["segment edge"] = int(edge.sum())
    keep &= ~edge
    tilt = np.degrees(np.arccos(np.clip(cnormal[:, 2], -1.0, 1.0)))
    tilted = keep & (tilt > pc.max_tilt_deg)
    rejected["tilted"] = int(tilted.sum())
    keep &= ~tilted
    # the drag from the target point p = middle - drag/2 to p + drag stays on the segment
    drag = np.asarray(pc.drag_m, dtype=np.float64)
    tree = smap.surface_tree()
    steps = max(2, int(math.ceil(np.linalg.norm(drag) / vs)) + 1)
    ts = np.linspace(-0.5, 0.5, steps)
    cand = np.flatnonzero(keep)
    mid = pts[centre[cand]]
    path = mid[:, None, :] + ts[None, :, None] * drag
    dist, near = tree.query(path.reshape(-1, 3))
    on = ((labels[near] == np.repeat(c_lab[cand], steps)) & (dist <= 1.5 * vs)).reshape(-1, steps).all(axis=1)
    rejected["drag leaves the segment"] = int(np.sum(~on))
    cand = cand[on]
    target = pts[centre[cand]] - 0.5 * drag
    if valid is not None:
        good = np.zeros(cand.size, dtype=bool)
        for i, (p, nrm) in enumerate(zip(target, cnormal[cand])):
            try:
                good[i] = bool(valid(tuple(float(v) for v in p), tuple(float(v) for v in nrm)))
            except ValueError:
                good[i] = False
        rejected["not valid"] = int(np.sum(~good))
        cand, target = cand[good], target[good]
    if cand.size == 0:
        return plan
    pool = target.copy()
    # ---------------------------------------------------------------- bound, then value the best bounds
    cell_err = np.bincount(cell, weights=gain_v, minlength=n_cell)
    ctree = type(tree)(mean)
    near_cells = ctree.query_ball_point(target, rc.radius_m)
    lens = np.fromiter((len(js) for js in near_cells), dtype=np.int64, count=len(near_cells))
    flat_cells = np.fromiter((j for js in near_cells for j in js), dtype=np.int64, count=int(lens.sum()))
    owner = np.repeat(np.arange(cand.size), lens)
    same = c_lab[flat_cells] == c_lab[cand][owner]
    bound = np.bincount(owner[same], weights=cell_err[flat_cells[same]], minlength=cand.size)
    # the best bounds, at most per_segment of them on one segment (its candidates are near repeats)
    seg = c_lab[cand]
    o = np.lexsort((-bound, seg))
    first = np.r_[0, np.flatnonzero(seg[o][1:] != seg[o][:-1]) + 1]
    rank = np.empty(o.size, dtype=np.int64)
    rank[o] = np.arange(o.size) - np.repeat(first, np.diff(np.r_[first, o.size]))
    top = np.flatnonzero(rank < pc.per_segment)
    top = top[np.argsort(-bound[top], kind="stable")][: pc.max_candidates]
    cand, target = cand[top], target[top]
    regions = [select_segment(smap, p, labels, rc) for p in target]
    idx_of = [np.searchsorted(snap_keys(smap), r.sorted_keys()) for r in regions]
    listed, group, weight = [], [], []
    for g, ix in enumerate(idx_of):
        if ix.size > pc.max_listed_voxels:
            ix = ix[np.linspace(0, ix.size - 1, pc.max_listed_voxels).round().astype(np.int64)]
        listed.append(ix)
        group.append(np.full(ix.size, g))
        weight.append(np.full(ix.size, len(regions[g]) / max(ix.size, 1)))
    li, gi, wi = np.concatenate(listed), np.concatenate(group), np.concatenate(weight)
    # value each (candidate, state) once, weighted by how many listed voxels share it
    lstate, linv = _unique_rows(np.concatenate([gi[:, None].astype(np.float64), inv[li, None].astype(np.float64)],
                                               axis=1))
    lw = np.bincount(linv, weights=wi, minlength=lstate.shape[0])
    st = ustate[lstate[:, 1].astype(np.int64)]
    belief = smap.belief_model.beliefs(st[:, 2:], st[:, 0].astype(np.int64), smap.history)
    tv = touch_value(belief, lstate[:, 0].astype(np.int64), thr, len(regions), lw,
                     nodes=psi_nodes(smap.table, pc.n_nodes), class_weight=pc.class_weight)
    pb = np.array([float(pb_v[ix].mean()) if ix.size else math.nan for ix in idx_of])
    names = smap.class_names
    # a segment's class: the argmax of its voxels' mean posterior class probabilities (as Segment's)
    probs_v = uq.class_probs[inv]
    seg_class = np.argmax(np.stack([np.bincount(labels, weights=probs_v[:, c], minlength=sizes.size)
                                    for c in range(probs_v.shape[1])], axis=1), axis=1)
    out = [Candidate(point_m=tuple(float(v) for v in target[i]), normal=tuple(float(v) for v in cnormal[cand[i]]),
                     segment=int(c_lab[cand[i]]), class_name=names[int(seg_class[c_lab[cand[i]]])], region=regions[i],
                     gain=float(tv.gain[i]), err_now=float(tv.err_now[i]), err_after=float(tv.err_after[i]),
                     prob_below=float(pb[i]), psi_mean=float(tv.psi_mean[i]), class_gain=float(tv.class_gain[i]))
           for i in range(len(regions))]
    out.sort(key=lambda c: -c.gain)
    return Plan(out, thr, plan.err_total, n, labels, rejected, pool)


def snap_keys(smap: Any) -> np.ndarray:
    """Sorted packed keys of the surface snapshot (cached in it)."""
    from .base import pack_keys

    snap = smap.surface_snapshot()
    if "keys" not in snap:
        snap["keys"] = pack_keys(snap["vox"])
    return snap["keys"]
