"""Region selection on a map's surface: the voxels a touch applies to (numpy/scipy only).

A touch updates a :class:`~estimator.map.base.Region` of surface voxels:
:func:`select_radius` (a ball), :func:`select_flood` (the connected same-class part in a
ball, the geometric stand-in for the seed's FastSAM segment), :func:`select_mask` (what a
pixel mask sees in a frame) and :func:`segments` (the whole surface split into parts, by the
labels of :func:`segment_labels`). The functions read the surface snapshot of a grid
(:class:`Surface`: ``config``, ``surface_snapshot()``, ``surface_tree()``, as
:class:`~estimator.map.integrate.VoxelGrid` has them); :func:`select_flood`'s class of a voxel
comes from the caller (its current posterior argmax).

Regions without ground truth (:class:`RegionConfig`, :func:`segment_labels`,
:func:`select_segment`): the surface is split into parts of 26-connected voxels whose
neighbours share the network's most frequent label, have similar fused colour and continuous surface
normals (the TSDF gradient, :func:`surface_normals`); a touch updates the part that holds
the contact voxel, cut to a ball of ``RegionConfig.radius_m`` around the contact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from .base import Frame, MapConfig, Region, check_pose, pack_keys
from .query import MapQuery

__all__ = ["Segment", "Surface", "RegionConfig", "select_radius", "select_flood", "select_mask", "segments",
           "segment_labels", "select_segment", "surface_normals", "surface_colours", "describe_region"]


class Surface(Protocol):
    """What selection reads of a grid: its config and its cached surface snapshot."""

    config: MapConfig

    def surface_snapshot(self) -> dict[str, Any]: ...

    def surface_tree(self) -> Any: ...


@dataclass(frozen=True)
class RegionConfig:
    """How a touch's region is cut out of the map's surface (what the system knows, no ground truth).

    Two 26-neighbouring surface voxels belong to the same part when (each test can be switched
    off): the network saw them as the same class, i.e. their most frequent labels over the
    frames agree (``same_class``); their fused colours differ
    by at most ``colour_tol`` (Euclidean RGB distance on a 0-1 scale: the demo's texture changes a
    voxel's colour by up to ~0.07 from its neighbour's, the ice / snow edge by ~0.27; ``None`` =
    off); their surface normals differ by at most ``normal_tol_deg`` degrees (``None`` = off; a
    voxel without a normal estimate passes). The region of a touch at a contact point is the part
    holding the surface voxel nearest the contact, cut to the ball of ``radius_m`` (m) around it,
    so that one touch never speaks for a whole floor. Parts smaller than ``min_voxels`` are not
    offered as segments (a touch still selects them).

    Why the labels and not the posterior's argmax class: where vision cannot tell two classes
    apart (the demo's network calls concrete "rock"; the calibrated vision model then gives such
    a voxel about 50/50 rock / concrete), the posterior argmax flips from voxel to voxel with
    small differences in the label counts, and cut a patch into pieces (72-97 % of a demo patch
    in its largest same-argmax part, seed 0). The network's labels are the same across the
    patch: by them, 96-100 % (seeds 0-2), every part pure. Touches do not change the labels, so
    a touched part stays one part with its untouched rest. (A distance between label
    frequencies, tried as well, chains across patch edges through voxels carrying both labels.)
    """

    radius_m: float = 0.2
    colour_tol: float | None = 0.12
    normal_tol_deg: float | None = 20.0
    same_class: bool = True
    min_voxels: int = 20
    #: what "the same class" compares: "labels" (the network's most frequent label) or "argmax"
    #: (the posterior's argmax class: the rule of sessions logged before 2026-12-18, kept so that
    #: ``feelit replay`` recomputes them as they ran)
    class_from: str = "labels"
    #: move edge rows to the part beside them (:func:`segment_labels`; False: the rule before 2026-12-18)
    edge_rows: bool = True

    def __post_init__(self) -> None:
        check_radius(self.radius_m)
        if self.colour_tol is not None and not (math.isfinite(self.colour_tol) and self.colour_tol > 0):
            raise ValueError(f"region colour_tol must be positive (0-1 RGB distance) or None, got {self.colour_tol!r}")
        if self.normal_tol_deg is not None and not (math.isfinite(self.normal_tol_deg)
                                                    and 0 < self.normal_tol_deg <= 180):
            raise ValueError(f"region normal_tol_deg must be in (0, 180] or None, got {self.normal_tol_deg!r}")
        if isinstance(self.min_voxels, bool) or int(self.min_voxels) != self.min_voxels or self.min_voxels < 1:
            raise ValueError(f"region min_voxels must be a positive integer, got {self.min_voxels!r}")
        if self.class_from not in ("labels", "argmax"):
            raise ValueError(f"region class_from must be 'labels' or 'argmax', got {self.class_from!r}")


@dataclass(frozen=True)
class Segment:
    """A connected same-class part of the map's surface (see :meth:`SemanticMap.segments`).

    ``certainty``: mean posterior probability of ``class_name`` over its voxels;
    ``mean``/``sd``: mean posterior predictive mean / sd of the property;
    ``prob_below``: mean P(property < threshold) when a threshold was given;
    ``contact_m``: the segment voxel nearest its centroid (world, m).
    """

    region: Region
    class_index: int
    class_name: str
    n_voxels: int
    certainty: float
    mean: float
    sd: float
    prob_below: float | None
    contact_m: tuple[float, float, float]



def check_point(point: Any) -> np.ndarray:
    """A contact point as a float64 (3,) array (m); ``ValueError`` unless 3 finite numbers."""
    p = np.asarray(point, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"contact point must be 3 finite numbers (m), got {point!r}")
    return p


def check_radius(radius_m: float) -> float:
    """A selection radius (m) as float; ``ValueError`` unless positive and finite."""
    r = float(radius_m)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius_m must be positive, got {radius_m!r}")
    return r


def select_radius(surface: Surface, point: Any, radius_m: float) -> Region:
    """All surface voxels within ``radius_m`` of ``point`` (m, world frame)."""
    p = check_point(point)
    r = check_radius(radius_m)
    snap = surface.surface_snapshot()
    if snap["vox"].shape[0] == 0:
        raise ValueError("the map has no surface voxels yet")
    idx = np.asarray(surface.surface_tree().query_ball_point(p, r), dtype=np.int64)
    return Region.of_voxels(snap["vox"][idx], surface.config.voxel_size_m, "radius", p)


def select_flood(surface: Surface, point: Any, radius_m: float, classify: Callable[[np.ndarray], np.ndarray],
                 k: int, class_index: int | None = None) -> Region:
    """Connected surface voxels of one class within ``radius_m``.

    ``classify``: (M, 3) voxel coordinates -> (M,) class index (the map passes the
    posterior argmax). Starting at the surface voxel nearest ``point``, the 26-connected
    component of surface voxels of class ``class_index`` (default: the starting voxel's
    class; ``k`` classes), restricted to the ball of radius ``radius_m`` around
    ``point``. Vectorised: a dense occupancy grid over the ball and ``scipy.ndimage.label``.
    """
    from scipy import ndimage

    p = check_point(point)
    r = check_radius(radius_m)
    vs = surface.config.voxel_size_m
    snap = surface.surface_snapshot()
    if snap["vox"].shape[0] == 0:
        raise ValueError("the map has no surface voxels yet")
    tree = surface.surface_tree()
    idx = np.asarray(tree.query_ball_point(p, r), dtype=np.int64)
    if idx.size == 0:
        raise ValueError(f"no surface voxel within {r} m of {p.tolist()}")
    vox = snap["vox"][idx]
    cls = classify(vox)
    d = np.linalg.norm(vox * vs - p, axis=1)
    if class_index is None:
        class_index = int(cls[np.argmin(d)])
    elif not 0 <= int(class_index) < k:
        raise ValueError(f"class_index must be in [0, {k}), got {class_index!r}")
    same = cls == class_index
    if not np.any(same):
        return Region.of_voxels(np.zeros((0, 3), dtype=np.int64), vs, "flood", p)
    start = np.flatnonzero(same)[np.argmin(d[same])]
    lo = vox.min(axis=0)
    shape = tuple(int(s) for s in vox.max(axis=0) - lo + 1)
    occ = np.zeros(shape, dtype=bool)
    rel = vox - lo
    occ[rel[same, 0], rel[same, 1], rel[same, 2]] = True
    lab, _ = ndimage.label(occ, structure=np.ones((3, 3, 3), dtype=bool))
    comp = lab[rel[:, 0], rel[:, 1], rel[:, 2]]
    keep = same & (comp == comp[start])
    return Region.of_voxels(vox[keep], vs, "flood", p)


def segments(surface: Surface, query_voxels: Callable[[np.ndarray, float | None], MapQuery],
             class_names: Sequence[str], labels: np.ndarray, min_voxels: int = 20,
             threshold: float | None = None) -> list[Segment]:
    """The parts of the surface, largest first.

    ``query_voxels(vox, threshold)``: the map's beliefs of voxels. Surface voxels are
    26-connected neighbours when their coordinates differ by at most one on every axis
    (found by key lookups, a sparse graph and
    ``scipy.sparse.csgraph.connected_components``; no dense grid). Each
    :class:`Segment` carries its :class:`Region`, class, size, mean posterior
    probability of its class (``certainty``), mean E[property] and sd, and a contact
    point (the segment voxel nearest its centroid). Segments smaller than
    ``min_voxels`` are left out. ``labels``: (M,) part of each surface voxel, snapshot order
    (:func:`segment_labels`). A segment's class is the argmax of its voxels' mean posterior
    class probabilities.
    """
    snap = surface.surface_snapshot()
    vox = snap["vox"]
    n = vox.shape[0]
    if n == 0:
        return []
    q = query_voxels(vox, threshold)
    keys = pack_keys(vox)  # sorted (the snapshot is sorted by key)
    comp = np.asarray(labels, dtype=np.int64).reshape(-1)
    if comp.shape != (n,):
        raise ValueError(f"labels must be one part per surface voxel ({n}), got shape {np.shape(labels)}")
    sizes = np.bincount(comp)
    out = []
    vs = surface.config.voxel_size_m
    for cid in np.argsort(-sizes, kind="stable"):
        if sizes[cid] < max(min_voxels, 1):  # part ids emptied by the edge rows have no voxels
            break
        sel = np.flatnonzero(comp == cid)
        cls = int(np.argmax(q.class_probs[sel].mean(axis=0)))
        pts = vox[sel] * vs
        centre = pts[np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1))]
        out.append(Segment(
            region=Region(vox[sel], vs, "segment", tuple(float(x) for x in centre), keys=keys[sel]),
            class_index=cls, class_name=class_names[cls], n_voxels=int(sel.size),
            certainty=float(q.class_probs[sel, cls].mean()), mean=float(q.mean[sel].mean()),
            sd=float(q.sd[sel].mean()),
            prob_below=float(q.prob_below[sel].mean()) if q.prob_below is not None else None,
            contact_m=tuple(float(x) for x in centre)))
    return out


def select_mask(surface: Surface, mask: Any, frame: Frame) -> Region:
    """Surface voxels seen through the True pixels of ``mask`` in ``frame``.

    A surface voxel is selected when it projects into a masked pixel (same
    convention as integration) whose depth agrees with the voxel's depth to
    within the label band (so hidden voxels are not selected).
    """
    m = np.asarray(mask)
    if m.dtype != bool:
        raise ValueError(f"mask must be a boolean image, got {m.dtype}")
    depth = frame.depth_m()
    if m.shape != depth.shape:
        raise ValueError(f"mask shape {m.shape} does not match the frame's depth {depth.shape}")
    K = np.asarray(frame.intrinsics, dtype=np.float64)
    T_cw = np.linalg.inv(check_pose(frame.pose))
    snap = surface.surface_snapshot()
    vox = snap["vox"]
    P = vox.astype(np.float64) * surface.config.voxel_size_m
    Pc = P @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Pc[:, 2]
    zs = np.where(z > 1e-6, z, 1.0)
    u = np.floor((K[0, 0] * Pc[:, 0] + K[0, 1] * Pc[:, 1]) / zs + K[0, 2]).astype(np.int64)
    v = np.floor(K[1, 1] * Pc[:, 1] / zs + K[1, 2]).astype(np.int64)
    H, W = depth.shape
    ok = (z > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    sel = np.zeros(vox.shape[0], dtype=bool)
    iu, iv = u[ok], v[ok]
    d = depth[iv, iu]
    sel[ok] = m[iv, iu] & (d > 0) & (np.abs(d - z[ok]) <= surface.config.band_m)
    return Region.of_voxels(vox[sel], surface.config.voxel_size_m, "mask")


# ---------------------------------------------------------------------------- regions without ground truth

#: the 13 offsets of a voxel's 26-neighbourhood that come after it in key order (each pair once)
_HALF_NEIGHBOURS = tuple((dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                         if (dx, dy, dz) > (0, 0, 0))


# an edge row joins across a normal change of at most this (the table's edge turns the TSDF normal
# by 40-55 degrees; a box's faces meet at 90), and is a part with at least this share of its voxels
# cut from another part by colour or normals alone (a one- or two-voxel-wide row: all of them; a
# box's 5 x 8 cm side: about half)
_EDGE_ROW_COS = math.cos(math.radians(60.0))
_EDGE_ROW_SHARE = 0.9


def region_classes(config: RegionConfig, counts: Any, argmax: Callable[[], np.ndarray]) -> np.ndarray | None:
    """The ``classes`` :func:`segment_labels` compares under ``config``: None when ``same_class`` is
    off, else the network's :func:`majority_label` of the (M, C) label ``counts``, or, for
    ``class_from = "argmax"``, the posterior argmax class (``argmax()``, called only then)."""
    if not config.same_class:
        return None
    return np.asarray(argmax(), dtype=np.int64) if config.class_from == "argmax" else majority_label(counts)


def majority_label(counts: Any) -> np.ndarray:
    """(M,) int each voxel's most frequent label over the frames, from its (M, C) label counts
    (-1 for a voxel no frame labelled; a tie goes to the lower class index)."""
    c = np.asarray(counts, dtype=np.float64)
    return np.where(c.sum(axis=1) > 0, np.argmax(c, axis=1), -1).astype(np.int64)


def segment_labels(vox: np.ndarray, classes: np.ndarray | None = None, colours: np.ndarray | None = None,
                   normals: np.ndarray | None = None, config: RegionConfig | None = None) -> np.ndarray:
    """(M,) int component label of each surface voxel (M, 3), sorted by packed key.

    Neighbours (26-connected: coordinates differ by at most one on every axis, found by key
    lookups, no dense grid) are joined when every given criterion holds: the same ``classes``
    entry (the map uses :func:`majority_label`); ``colours`` (M, 3, 0-1) within
    ``config.colour_tol``; ``normals`` (M, 3 unit, NaN = unknown) within ``config.normal_tol_deg``
    (a pair with an unknown normal passes). Components by
    ``scipy.sparse.csgraph.connected_components``.

    Then the edge rows move to the parts beside them (:func:`_absorb_edge_rows`): a part whose
    voxels are nearly all cut from other parts by colour or normals alone (same class, normals
    within 60 degrees) is a row of
    voxels along an edge. Between two patches the fused colour of a voxel blends both sides, so
    the colour test cuts it from both; at the table's edge the TSDF normal turns 40-55 degrees
    towards the side face. Its label and its neighbours still say which part it belongs to. On
    the demo's maps these rows held 11-20 voxels of each 600-voxel patch (2-3 %), all on the
    patch's outermost ring.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    cfg = config or RegionConfig()
    vox = np.asarray(vox, dtype=np.int64).reshape(-1, 3)
    n = vox.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    keys = pack_keys(vox)
    if n > 1 and not np.all(keys[1:] > keys[:-1]):
        raise ValueError("segment_labels needs voxels sorted by packed key, without repeats")
    col_tol2 = None if colours is None or cfg.colour_tol is None else float(cfg.colour_tol) ** 2
    cos_tol = None if normals is None or cfg.normal_tol_deg is None else math.cos(math.radians(cfg.normal_tol_deg))
    rows, cols, soft_a, soft_b = [], [], [], []
    for off in _HALF_NEIGHBOURS:
        nk = pack_keys(vox + off)
        pos = np.minimum(np.searchsorted(keys, nk), n - 1)
        hit = keys[pos] == nk
        if classes is not None:
            hit &= classes[pos] == classes
        close = np.ones(n, dtype=bool)
        soft = hit.copy()
        if cos_tol is not None:
            dot = np.sum(normals[pos] * normals, axis=1)
            close &= ~(dot < cos_tol)  # NaN (an unknown normal) passes
            soft &= ~(dot < _EDGE_ROW_COS)
        if col_tol2 is not None:
            close &= np.sum((colours[pos] - colours) ** 2, axis=1) <= col_tol2
        soft &= ~close
        soft_a.append(np.flatnonzero(soft))
        soft_b.append(pos[soft])
        hit &= close
        rows.append(np.flatnonzero(hit))
        cols.append(pos[hit])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    g = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    comp = comp.astype(np.int64)
    if not cfg.edge_rows:
        return comp
    return _absorb_edge_rows(comp, np.concatenate(soft_a), np.concatenate(soft_b))


def _absorb_edge_rows(comp: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``comp`` with the voxels of edge rows moved to the parts beside them.

    ``(a[i], b[i])``: neighbour pairs of the same class that fail the colour or normal test
    (normals at most 60 degrees apart). A part is an edge row when at least 90 % of its voxels
    are in such a pair with another part. Each of its voxels in a pair with a part that is not
    an edge row moves to the one of those it has the most pairs with (a voxel between two
    patches goes to its own side: its neighbours there share its label)."""
    sa, sb = np.concatenate([a, b]), np.concatenate([b, a])
    cross = comp[sa] != comp[sb]
    sa, sb = sa[cross], sb[cross]
    if sa.size == 0:
        return comp
    n_parts = int(comp.max()) + 1
    has = np.zeros(comp.size, dtype=bool)
    has[sa] = True
    row = np.bincount(comp, weights=has, minlength=n_parts) >= _EDGE_ROW_SHARE * np.bincount(comp, minlength=n_parts)
    use = row[comp[sa]] & ~row[comp[sb]]
    if not np.any(use):
        return comp
    va, pb = sa[use], comp[sb[use]]
    pair, count = np.unique(va * n_parts + pb, return_counts=True)
    vox_i, part = pair // n_parts, pair % n_parts
    order = np.lexsort((-count, vox_i))  # per voxel, the part it shares the most pairs with first
    first = np.ones(order.size, dtype=bool)
    first[1:] = vox_i[order][1:] != vox_i[order][:-1]
    out = comp.copy()
    out[vox_i[order][first]] = part[order][first]
    return out


def surface_colours(surface: Any) -> np.ndarray:
    """(M, 3) fused RGB colour (0-1) of the surface voxels (the snapshot's order)."""
    snap = surface.surface_snapshot()
    if snap["flat"].size == 0:
        return np.zeros((0, 3))
    return surface.gather("color", snap["flat"]).astype(np.float64) / 255.0


def surface_normals(surface: Any) -> np.ndarray:
    """(M, 3) outward unit surface normals of the surface voxels (world frame), NaN where unknown.

    The normalised gradient of the fused TSDF (positive in front of the surface, so the gradient
    points away from it): central differences of the neighbours' signed distances along each
    axis, one-sided where one neighbour is unobserved (weight 0 or not allocated), unknown
    where both are on some axis.
    """
    snap = surface.surface_snapshot()
    vox = snap["vox"]
    m = vox.shape[0]
    if m == 0:
        return np.zeros((0, 3))
    f0 = surface.gather("tsdf", snap["flat"]).astype(np.float64)
    grad = np.zeros((m, 3))
    known = np.ones(m, dtype=bool)
    for axis in range(3):
        vals, oks = [], []
        for sgn in (1, -1):
            off = np.zeros(3, dtype=np.int64)
            off[axis] = sgn
            flat = surface.flat_of_voxels(vox + off)
            ok = flat >= 0
            v = np.zeros(m)
            if np.any(ok):
                v[ok] = surface.gather("tsdf", flat[ok])
                w = np.zeros(m)
                w[ok] = surface.gather("weight", flat[ok])
                ok &= w > 0
            vals.append(v)
            oks.append(ok)
        (fp, fm), (okp, okm) = vals, oks
        grad[:, axis] = np.where(okp & okm, 0.5 * (fp - fm), np.where(okp, fp - f0, np.where(okm, f0 - fm, 0.0)))
        known &= okp | okm
    norm = np.linalg.norm(grad, axis=1)
    known &= norm > 0
    out = np.full((m, 3), np.nan)
    out[known] = grad[known] / norm[known, None]
    return out


def select_segment(surface: Surface, point: Any, labels: np.ndarray, config: RegionConfig | None = None) -> Region:
    """The region a touch at ``point`` (m) updates: the part of ``labels`` (:func:`segment_labels`
    of the surface snapshot) that most of the surface voxels within 2 cm (at least 2.5 voxels) of
    ``point`` belong to (the single nearest voxel may be a speck of label noise; the contact point
    also sits a little below the surface under load), cut to the ball of ``config.radius_m``."""
    cfg = config or RegionConfig()
    p = check_point(point)
    snap = surface.surface_snapshot()
    vox = snap["vox"]
    if vox.shape[0] == 0:
        raise ValueError("the map has no surface voxels yet")
    tree = surface.surface_tree()
    _, start = tree.query(p)
    near = np.asarray(tree.query_ball_point(p, max(0.02, 2.5 * surface.config.voxel_size_m)), dtype=np.int64)
    if near.size:
        labs, counts = np.unique(labels[near], return_counts=True)
        label = labs[int(np.argmax(counts))]
    else:
        label = labels[start]
    idx = np.asarray(tree.query_ball_point(p, cfg.radius_m), dtype=np.int64)
    keep = idx[labels[idx] == label] if idx.size else np.array([start], dtype=np.int64)
    if keep.size == 0:
        keep = np.array([start], dtype=np.int64)
    return Region.of_voxels(vox[keep], surface.config.voxel_size_m, "segment", p)


def describe_region(region: Region, point: Any = None) -> str:
    """One line for a plan: voxel count, bounding-box extent (cm) and the farthest voxel from ``point``."""
    n = len(region)
    if n == 0:
        return "no map voxel (the answer uses an uninformative prior; the map is not updated)"
    pts = region.points()
    ext = (pts.max(axis=0) - pts.min(axis=0) + region.voxel_size_m) * 100.0
    text = f"{n} voxels, extent {ext[0]:.0f} x {ext[1]:.0f} x {ext[2]:.0f} cm"
    if point is not None:
        r = float(np.max(np.linalg.norm(pts - check_point(point), axis=1)))
        text += f", up to {r * 100:.0f} cm from the contact"
    return text
