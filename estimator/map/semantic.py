"""A semantic TSDF map on open3d that camera frames and touches update.

:class:`SemanticMap` is the one object a user holds. It is a
:class:`~estimator.map.integrate.VoxelGrid` (TSDF, colour and raw label counts, fused by
:meth:`integrate`) that also keeps a :class:`~estimator.map.history.TouchHistory` (the
measurements each voxel has felt), answers queries through a
:class:`~estimator.map.query.BeliefModel` (the estimator's ``RegionBelief`` or
``PopulationBelief`` of counts and history), selects regions to touch
(:mod:`estimator.map.select`) and saves / loads itself (:mod:`estimator.map.io`).
Touches (seed Algorithm 2, lines 8-10) and camera frames commute in the region model, so
a query's ``from_vision(table, alpha_now).touch(psi_1)...touch(psi_n)`` equals the spec's
``belief.touch(...).add_vision(increment)`` for frames integrated after a touch.

Frames and units
----------------
World frame: any right-handed metric frame (metres); poses are camera-to-world
4x4 rigid transforms with the camera's x right, y down, z forward (OpenCV /
open3d convention). Intrinsics follow open3d's pinhole convention: pixel
``(u, v)`` covers ``[u, u+1) x [v, v+1)`` so that a camera point projects to
``floor(fx x/z + cx)``; open3d's ``RaycastingScene.create_rays_pinhole`` casts
pixel ``(u, v)`` through ``(u + 0.5, v + 0.5)`` and ``VoxelBlockGrid.integrate``
truncates projected coordinates, so both agree with that convention.
"""
from __future__ import annotations

import logging
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from . import select
from .base import Frame, MapConfig, Region
from .history import TouchHistory, TouchRecord
from .integrate import VoxelGrid
from .checks import short
from .io import RECORDED_VISION, check_grid, load_vision, read_grid, read_meta, read_touch, write_map
from .query import BeliefModel, MapQuery

log = logging.getLogger(__name__)

__all__ = ["SemanticMap"]


class SemanticMap(VoxelGrid):
    """Semantic TSDF map: geometry, label counts, and sparse touch evidence.

    ``table``: the estimator's ``MaterialTable`` (class names, per-class
    property model). ``model``: ``"region"`` (spec model B, exact; default) or
    ``"population"`` (model A, the seed's Algorithm 1). ``kappa0``/``strength``
    are passed to ``from_vision``; ``vision`` is an optional calibrated
    ``VisionModel`` (issue 8), passed through when given. The attributes
    ``table``, ``model``, ``kappa0``, ``strength`` and ``vision`` are read at every
    query (e.g. ``vision = None`` answers with the seed's counts from then on).
    """

    def __init__(
        self,
        table: Any,
        config: MapConfig | None = None,
        *,
        model: str = "region",
        kappa0: float = 1.0,
        strength: float = 40.0,
        vision: Any = None,
    ) -> None:
        config = config or MapConfig()
        names = list(getattr(table, "names", None) or getattr(table, "classes", None) or [])
        if not names:
            raise ValueError("table has no class names")
        if model not in ("region", "population"):
            raise ValueError(f"model must be 'region' or 'population', got {model!r}")
        if model == "population" and vision is not None:
            raise ValueError("a calibrated vision model is only supported with model='region'")
        self.table = table
        self.class_names: list[str] = [str(n) for n in names]
        self.model = model
        self.kappa0 = float(kappa0)
        self.strength = float(strength)
        self.vision = vision
        super().__init__(len(self.class_names), config)
        self.history = TouchHistory()
        self.touches: list[TouchRecord] = []

    # ------------------------------------------------------------------ beliefs and queries

    @property
    def belief_model(self) -> BeliefModel:
        """The belief settings in use (made from the current attributes)."""
        return BeliefModel(self.table, self.k, self.model, self.kappa0, self.strength, self.vision)

    @property
    def alpha_init(self) -> float:
        """The Dirichlet base added to every voxel's label counts (see :meth:`BeliefModel.alpha`)."""
        return self.belief_model.alpha_init

    def beliefs_voxels(self, vox: np.ndarray) -> Any:
        """The estimator belief of each voxel (integer coordinates (M, 3)), batched over M
        (see :meth:`BeliefModel.beliefs`)."""
        vox = np.asarray(vox, dtype=np.int64).reshape(-1, 3)
        counts, _ = self.counts_of_voxels(vox)
        return self.belief_model.beliefs(counts, self.history.ids_of(vox), self.history)

    def query_voxels(self, vox: np.ndarray, threshold: float | None = None, *, use_touches: bool = True) -> MapQuery:
        """Like :meth:`query` but at integer voxel coordinates (M, 3).

        ``use_touches=False`` answers from the camera evidence alone (the "vision
        only" belief), ignoring stored touches.
        """
        vox = np.asarray(vox, dtype=np.int64).reshape(-1, 3)
        counts, observed = self.counts_of_voxels(vox)
        hist = self.history.ids_of(vox) if use_touches else np.zeros(vox.shape[0], dtype=np.int32)
        return self.belief_model.answer(counts, observed, hist, self.history, threshold)

    def query(self, points: Any, threshold: float | None = None, *, use_touches: bool = True) -> MapQuery:
        """Batched beliefs at (N, 3) world points (m): each point's nearest voxel.

        Unobserved points get the prior (alpha = 1). ``threshold``: also compute
        P(property < threshold). ``use_touches=False``: vision evidence only.
        """
        return self.query_voxels(self.voxel_coords(points), threshold, use_touches=use_touches)

    def class_probs(self, points: Any) -> np.ndarray:
        """(N, k) posterior class probabilities at world points."""
        return self.query(points).class_probs

    def argmax(self, points: Any) -> np.ndarray:
        """(N,) most probable class index at world points."""
        return self.query(points).argmax

    def property_mean_sd(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """Posterior predictive mean and sd of the property at world points."""
        q = self.query(points)
        return q.mean, q.sd

    def prob_below(self, points: Any, x: float) -> np.ndarray:
        """P(property < x) at world points."""
        return self.query(points, threshold=x).prob_below  # type: ignore[return-value]

    def surface_query(self, threshold: float | None = None, *, use_touches: bool = True) -> tuple[np.ndarray, MapQuery]:
        """(surface points (M, 3), their :class:`MapQuery`)."""
        snap = self.surface_snapshot()
        pts = snap["vox"].astype(np.float64) * self.config.voxel_size_m
        return pts, self.query_voxels(snap["vox"], threshold, use_touches=use_touches)

    def vision_argmax(self, points: Any) -> np.ndarray:
        """(N,) argmax of the raw label counts (vision only, no touches; -1 if no labels)."""
        c = self.label_counts(points)
        return np.where(c.sum(axis=1) > 0, np.argmax(c, axis=1), -1)

    # ------------------------------------------------------------------ region selection

    def select_radius(self, point: Any, radius_m: float) -> Region:
        """All surface voxels within ``radius_m`` of ``point`` (m, world frame)."""
        return select.select_radius(self, point, radius_m)

    def select_flood(self, point: Any, radius_m: float, class_index: int | None = None) -> Region:
        """Connected surface voxels of one argmax class within ``radius_m``.

        The geometric stand-in for the seed's FastSAM segment: starting at the
        surface voxel nearest ``point``, the 26-connected component of surface
        voxels whose current posterior argmax class equals ``class_index``
        (default: the starting voxel's class), restricted to the ball of radius
        ``radius_m`` around ``point`` (:func:`estimator.map.select.select_flood`).
        """
        return select.select_flood(self, point, radius_m, lambda vox: self.query_voxels(vox).argmax, self.k,
                                   class_index)

    def segments(self, min_voxels: int = 20, threshold: float | None = None,
                 config: select.RegionConfig | None = None) -> list[select.Segment]:
        """Connected parts of the surface the network saw as one class, largest first
        (:func:`estimator.map.select.segments`); with ``config`` also split where the colour or
        the surface normal jumps (:class:`~estimator.map.select.RegionConfig`; ``None``: by the
        labels alone)."""
        cfg = config if config is not None else select.RegionConfig(colour_tol=None, normal_tol_deg=None)
        return select.segments(self, self.query_voxels, self.class_names, self.segment_labels(cfg),
                               min_voxels, threshold)

    def segment_labels(self, config: select.RegionConfig | None = None) -> np.ndarray:
        """(M,) part label of every surface voxel (snapshot order) by what the map knows: the
        network's labels, fused colour, TSDF normals and connectedness
        (:func:`estimator.map.select.segment_labels`)."""
        cfg = config or select.RegionConfig()
        vox = self.surface_snapshot()["vox"]
        cls = select.region_classes(cfg, self.counts_of_voxels(vox)[0], lambda: self.query_voxels(vox).argmax)
        return select.segment_labels(vox, cls, self.surface_colours() if cfg.colour_tol is not None else None,
                                     self.surface_normals() if cfg.normal_tol_deg is not None else None, cfg)

    def select_segment(self, point: Any, config: select.RegionConfig | None = None,
                       labels: np.ndarray | None = None) -> Region:
        """The region a touch at ``point`` (m) updates, from what the map knows: the part of
        :meth:`segment_labels` holding the surface voxel nearest ``point``, cut to the ball of
        ``config.radius_m`` (:func:`estimator.map.select.select_segment`). ``labels``: reuse a
        labelling of the current surface."""
        cfg = config or select.RegionConfig()
        return select.select_segment(self, point, labels if labels is not None else self.segment_labels(cfg), cfg)

    def surface_normals(self) -> np.ndarray:
        """(M, 3) outward unit normals of the surface voxels (TSDF gradient; NaN where unknown)."""
        return select.surface_normals(self)

    def surface_colours(self) -> np.ndarray:
        """(M, 3) fused RGB colours (0-1) of the surface voxels."""
        return select.surface_colours(self)

    def select_mask(self, mask: Any, frame: Frame) -> Region:
        """Surface voxels seen through the True pixels of ``mask`` in ``frame``
        (depth-checked, so hidden voxels are not selected)."""
        return select.select_mask(self, mask, frame)

    # ------------------------------------------------------------------ touch

    def touch(self, region: Region, psi: float) -> TouchRecord:
        """Apply one property measurement ``psi`` to every voxel of ``region``.

        The measurement is validated by the estimator (NaN, inf or out of the
        table's range raises ``ValueError`` and nothing changes). Each touched
        voxel's history gains ``psi``; the voxels' beliefs become
        ``from_vision(alpha).touch(psi_1)...touch(psi)`` at query time, which
        composes with later frames (region model: touches and frames commute).
        Cost: O(M log M) integer work for M region voxels, no belief math.
        """
        if np.ndim(psi) != 0:
            raise ValueError(f"psi must be one scalar measurement, got shape {np.shape(psi)}")
        psi_f = float(self.table.check_psi(psi))
        if region.voxel_size_m != self.config.voxel_size_m:
            raise ValueError("region was selected on a map with a different voxel size")
        rk = region.sorted_keys()
        self.history = self.history.touched(rk, psi_f)
        rec = TouchRecord(psi=psi_f, n_voxels=int(rk.size), kind=region.kind, center_m=region.center_m)
        self.touches.append(rec)
        log.debug("touch psi=%g on %d voxels (%s region); %d voxels carry touches", psi_f, rk.size, region.kind,
                  self.history.n_voxels)
        return rec

    @property
    def n_touched_voxels(self) -> int:
        """How many voxels carry touch evidence."""
        return self.history.n_voxels

    def voxel_histories(self, vox: np.ndarray) -> np.ndarray:
        """(M,) int32 touch-history id of each voxel (integer coordinates (M, 3)); 0 = never touched.

        An id names one sequence of measurements (:meth:`touch_history`) for the map's lifetime:
        a touch moves each of its voxels from history ``h`` to the history ``h + (psi,)``.
        """
        return self.history.ids_of(np.asarray(vox, dtype=np.int64).reshape(-1, 3))

    def touch_history(self, hid: int) -> tuple[float, ...]:
        """The measurements of touch history ``hid``, in the order they were applied."""
        return self.history.history(hid)

    def memory_bytes(self) -> int:
        """Bytes held by the voxel attributes (allocated capacity) and the touch state."""
        return self.grid_bytes() + self.history.nbytes

    # ------------------------------------------------------------------ save / load

    def save(self, directory: str | os.PathLike) -> Path:
        """Write the map to ``directory`` (created): ``grid.npz``, ``touch.npz``, ``map.json``.

        A calibrated vision model is written as ``vision_model.toml`` (the format of
        ``feelit calibrate``) and recorded in ``map.json`` as ``vision_model: {file, sha256,
        name}`` (``null`` for the seed's Dirichlet counts), so :meth:`load` answers with the
        model the map was built with.
        """
        meta = {
            "config": asdict(self.config),
            "class_names": self.class_names,
            "table_name": str(getattr(self.table, "name", "")),
            "table_source": str(getattr(self.table, "source", "")),
            "model": self.model,
            "kappa0": self.kappa0,
            "strength": self.strength,
            "n_frames": self.n_frames,
            "touches": [asdict(t) for t in self.touches],
        }
        return write_map(directory, self.grid, self.history, meta, self.vision)

    @staticmethod
    def read_meta(directory: str | os.PathLike) -> dict[str, Any]:
        """The ``map.json`` of a saved map (``ValueError`` if it is not one)."""
        return read_meta(directory)

    @classmethod
    def load(cls, directory: str | os.PathLike, table: Any, *, vision: Any = RECORDED_VISION,
             device: str | None = None) -> "SemanticMap":
        """Read a map written by :meth:`save`; ``table`` must have the same class names.

        ``vision``: :data:`RECORDED_VISION` (default) = the vision model recorded in
        ``map.json`` (none for a map built with the seed's counts or saved before the
        record existed); ``None`` = the seed's Dirichlet counts; a ``VisionModel`` =
        that one instead of the recorded one.
        """
        d = Path(directory)
        meta = read_meta(d)  # every field checked
        cfg = dict(meta["config"])
        if device is not None:
            cfg["device"] = device
        config = MapConfig(**cfg)
        names = [str(n) for n in (getattr(table, "names", None) or getattr(table, "classes", None) or [])]
        if names != meta["class_names"]:
            raise ValueError(f"table classes {short(names)} do not match the map's {short(meta['class_names'])}")
        check_grid(d, config, len(names))  # before open3d sees it: a bad archive can abort the process
        history = read_touch(d)
        if isinstance(vision, str) and vision == RECORDED_VISION:
            vision = load_vision(meta["vision_model"], d)
        m = cls(table, config, model=meta["model"], kappa0=meta["kappa0"], strength=meta["strength"], vision=vision)
        if m.vision is not None:
            m.vision.check_table(table)
        grid = read_grid(d, config, m.k)
        m.grid = grid.to(m.device) if m.device != grid.hashmap().device else grid
        m.history = history
        m.n_frames = meta["n_frames"]
        m.touches = [TouchRecord(psi=t["psi"], n_voxels=t["n_voxels"], kind=t["kind"],
                                 center_m=tuple(t["center_m"]) if t["center_m"] is not None else None)
                     for t in meta["touches"]]
        return m
