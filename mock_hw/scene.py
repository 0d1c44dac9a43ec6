"""A synthetic table-top RGB-D scene: the mock camera for the semantic map.

The scene is a table top (a thin slab whose top face is ``z = table_z_m`` in the
world frame) tiled with rectangular material patches, plus a few axis-aligned
boxes standing on it. It is rendered with open3d's
:class:`open3d.t.geometry.RaycastingScene` from any camera pose:

- **depth**: the z-depth of the hit (for pinhole rays open3d's ``t_hit`` is the
  z-depth because the ray directions have unit z in the camera frame), with
  Kinect-like axial noise ``sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2`` m
  (Nguyen, Izadi & Lovell, "Modeling Kinect sensor noise", 3DIMPVT 2012),
  0 where a ray misses;
- **labels**: the true class index per pixel (``UNKNOWN_LABEL`` = 255 on misses);
- **patch ids**: which patch (0..P-1) or box (P..P+B-1) a pixel sees, -1 on misses;
- **color**: a per-class base colour with a position-dependent texture, Lambertian
  shading and sensor noise.

Truth for reports: :attr:`TableScene.patches` / :attr:`TableScene.boxes` (rectangles,
class, true friction coefficient ``mu``), :meth:`TableScene.patch_at` and
:meth:`TableScene.truth_at` for world points.

Conventions: world frame in metres, z up; poses are camera-to-world 4x4 with the
camera's x right, y down, z forward; pixel ``(u, v)`` covers
``[u, u+1) x [v, v+1)`` (open3d's pinhole convention; rays pass through the pixel
centres ``(u + 0.5, v + 0.5)``).
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = [
    "UNKNOWN_LABEL",
    "Patch",
    "Box",
    "Camera",
    "Render",
    "TableScene",
    "look_at",
    "default_patches",
    "default_boxes",
    "write_synthetic_folder",
    "segment_mask",
    "SCENE_RECORD",
    "scene_record",
    "demo_scene_record",
    "write_scene_record",
    "read_scene_record",
    "record_world_patches",
    "describe_record",
    "record_mismatch",
    "PatchReport",
    "MapEvaluation",
    "evaluate_map",
]

UNKNOWN_LABEL = 255

#: base RGB colour of each friction-table class (others: the low 24 bits of the name's CRC-32)
_BASE_RGB = {
    "concrete": (150, 150, 145),
    "grass": (70, 150, 60),
    "rock": (115, 100, 85),
    "wood": (180, 130, 75),
    "rubber": (45, 45, 50),
    "plastic": (60, 110, 210),
    "snow": (235, 238, 245),
    "ice": (170, 215, 235),
}


@dataclass(frozen=True)
class Patch:
    """A rectangle of one material on the table top (world frame, m).

    ``mu`` is the true coefficient of friction of this patch (rubber tip).
    """

    name: str
    class_name: str
    class_index: int
    mu: float
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x >= self.x_min_m) & (x < self.x_max_m) & (y >= self.y_min_m) & (y < self.y_max_m)

    @property
    def center_m(self) -> tuple[float, float]:
        return (0.5 * (self.x_min_m + self.x_max_m), 0.5 * (self.y_min_m + self.y_max_m))


@dataclass(frozen=True)
class Box:
    """An axis-aligned box standing on the table: footprint centre (x, y), size (sx, sy, sz) in m."""

    name: str
    class_name: str
    class_index: int
    mu: float
    center_xy_m: tuple[float, float]
    size_m: tuple[float, float, float]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (open3d pixel convention) and image size."""

    intrinsics: np.ndarray
    width: int
    height: int

    @classmethod
    def default(cls, width: int = 160, height: int = 120) -> "Camera":
        """A 58 x 45 degree field of view like a PrimeSense / RealSense at 640x480 (fx = 525 px there)."""
        f = 525.0 * width / 640.0
        K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
        return cls(K, int(width), int(height))


@dataclass(frozen=True)
class Render:
    """One rendered view. ``depth`` float32 m (noisy, 0 = miss); ``depth_true`` without noise;
    ``labels`` uint8 true class (255 = miss); ``patch_id`` int16 (-1 = miss, boxes after patches)."""

    color: np.ndarray
    depth: np.ndarray
    depth_true: np.ndarray
    labels: np.ndarray
    patch_id: np.ndarray
    pose: np.ndarray
    intrinsics: np.ndarray
    view_index: int


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose of a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    e = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - e
    n = np.linalg.norm(f)
    if n == 0:
        raise ValueError("eye and target coincide")
    f /= n
    r = np.cross(f, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(r) < 1e-9:
        raise ValueError("viewing direction is parallel to up")
    r /= np.linalg.norm(r)
    d = np.cross(f, r)  # camera y (down)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, d, f, e
    return T


def _names(table: Any) -> list[str]:
    return [str(n) for n in table.names]


def default_patches(table: Any, *, seed: int = 0, size_m: tuple[float, float] = (0.2, 0.3),
                    classes: Sequence[str] | None = None, offset_m: tuple[float, float] = (0.005, 0.005),
                    center_xy_m: tuple[float, float] = (0.0, 0.0)) -> list[Patch]:
    """One patch per class (default: every class of ``table``) on a 4-column grid centred near the origin.

    The grid is shifted by ``offset_m`` (default half a 1 cm voxel) so that patch
    edges fall on voxel faces of a map with 1 cm voxels (whose voxel samples sit at
    multiples of 1 cm): then no voxel centre lies on a patch edge. ``center_xy_m``
    moves the whole grid (keep it a multiple of 1 cm to keep that property).

    Each patch's true ``mu`` is drawn from its class's Gaussian (``table.mean``,
    ``table.std``) with ``seed``, clipped to ``[0.05, 1.5]``.
    """
    names = _names(table)
    classes = list(classes) if classes is not None else names
    rng = np.random.default_rng([seed, 1])
    cols = 4
    rows = int(math.ceil(len(classes) / cols))
    sx, sy = size_m
    x0 = center_xy_m[0] - cols * sx / 2.0 + offset_m[0]
    y0 = center_xy_m[1] - rows * sy / 2.0 + offset_m[1]
    out = []
    for i, c in enumerate(classes):
        ci = names.index(c)
        mu = float(np.clip(rng.normal(table.mean[ci], table.std[ci]), 0.05, 1.5))
        r, q = divmod(i, cols)
        out.append(Patch(f"P{i}-{c}", c, ci, mu, x0 + q * sx, x0 + (q + 1) * sx, y0 + r * sy, y0 + (r + 1) * sy))
    return out


def default_boxes(table: Any, *, seed: int = 0, center_xy_m: tuple[float, float] = (0.0, 0.0)) -> list[Box]:
    """Three small boxes (plastic, wood, rubber) standing near the table's edges, away from patch centres."""
    names = _names(table)
    rng = np.random.default_rng([seed, 2])
    # near table corners / edges, >= 9 cm from every patch centre (so a 6 cm touch region stays on its patch)
    spec = [("B0-plastic", "plastic", (-0.36, 0.26), (0.05, 0.05, 0.08)),
            ("B1-wood", "wood", (0.05, -0.27), (0.06, 0.05, 0.05)),
            ("B2-rubber", "rubber", (0.36, 0.26), (0.05, 0.05, 0.10))]
    out = []
    for name, c, xy, size in spec:
        if c not in names:
            continue
        ci = names.index(c)
        mu = float(np.clip(rng.normal(table.mean[ci], table.std[ci]), 0.05, 1.5))
        out.append(Box(name, c, ci, mu, (xy[0] + center_xy_m[0], xy[1] + center_xy_m[1]), size))
    return out


def _box_mesh(lo: Sequence[float], hi: Sequence[float]):
    import open3d as o3d

    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    m = o3d.geometry.TriangleMesh.create_box(*(hi - lo))
    m.translate(lo)
    return o3d.t.geometry.TriangleMesh.from_legacy(m)


class TableScene:
    """The synthetic table-top (see the module docstring).

    ``table``: an ``estimator.MaterialTable`` (class names, means, stds).
    ``patches``/``boxes``: default :func:`default_patches` / :func:`default_boxes`,
    centred at ``center_xy_m`` (e.g. in front of the robot base).
    ``depth_noise``: apply the axial noise model; ``seed`` makes noise and
    texture deterministic (with the view index).
    """

    def __init__(self, table: Any, patches: Sequence[Patch] | None = None, boxes: Sequence[Box] | None = None, *,
                 table_z_m: float = 0.0, thickness_m: float = 0.03, depth_noise: bool = True, seed: int = 0,
                 center_xy_m: tuple[float, float] = (0.0, 0.0)) -> None:
        import open3d as o3d

        self.table = table
        self.class_names = _names(table)
        self.patches: list[Patch] = (list(patches) if patches is not None
                                     else default_patches(table, seed=seed, center_xy_m=center_xy_m))
        self.boxes: list[Box] = (list(boxes) if boxes is not None
                                 else default_boxes(table, seed=seed, center_xy_m=center_xy_m))
        if not self.patches:
            raise ValueError("a scene needs at least one patch")
        self.table_z_m = float(table_z_m)
        self.center_xy_m = (float(center_xy_m[0]), float(center_xy_m[1]))
        self.depth_noise = bool(depth_noise)
        self.seed = int(seed)
        xs = [p.x_min_m for p in self.patches] + [p.x_max_m for p in self.patches]
        ys = [p.y_min_m for p in self.patches] + [p.y_max_m for p in self.patches]
        self.extent_m = (min(xs), max(xs), min(ys), max(ys))
        self._rc = o3d.t.geometry.RaycastingScene()
        x0, x1, y0, y1 = self.extent_m
        self._table_gid = self._rc.add_triangles(
            _box_mesh((x0, y0, self.table_z_m - thickness_m), (x1, y1, self.table_z_m)))
        self._box_gid: dict[int, int] = {}
        for j, b in enumerate(self.boxes):
            cx, cy = b.center_xy_m
            sx, sy, sz = b.size_m
            gid = self._rc.add_triangles(
                _box_mesh((cx - sx / 2, cy - sy / 2, self.table_z_m), (cx + sx / 2, cy + sy / 2, self.table_z_m + sz)))
            self._box_gid[gid] = j
        rgb = []
        for n in self.class_names:
            if n in _BASE_RGB:
                rgb.append(_BASE_RGB[n])
            else:
                h = zlib.crc32(n.encode("utf-8")) & 0xFFFFFF  # stable across runs (hash() of a str is salted)
                rgb.append(((h >> 16) & 255, (h >> 8) & 255, h & 255))
        self._base_rgb = np.array(rgb, dtype=np.float32)

    # ---------------------------------------------------------------- truth

    @property
    def center_m(self) -> np.ndarray:
        x0, x1, y0, y1 = self.extent_m
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, self.table_z_m])

    def world_patches(self, kinetic_ratio: float = 0.8, include_boxes: bool = True) -> list[Any]:
        """The scene's materials as ``mock_hw.world.Patch`` rectangles for the contact world.

        Each patch's ``mu`` is the static coefficient (what the probe measures);
        kinetic = ``kinetic_ratio * mu``. Box tops follow as raised patches
        (``height_m`` = box height; the world's last listed patch wins).
        """
        return record_world_patches(scene_record(self), kinetic_ratio, include_boxes)

    def patch_at(self, x: float, y: float) -> Patch | None:
        """The patch under table point (x, y) (m), or None off the table."""
        for p in self.patches:
            if p.x_min_m <= x < p.x_max_m and p.y_min_m <= y < p.y_max_m:
                return p
        return None

    def _patch_index(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        idx = np.full(x.shape, -1, dtype=np.int16)
        for i, p in enumerate(self.patches):
            idx[p.contains(x, y)] = i
        return idx

    def truth_at(self, points: Any, tol_m: float = 0.005) -> dict[str, np.ndarray]:
        """Ground truth at (N, 3) world points: ``class_index``, ``mu``, ``patch_id`` (-1 = none).

        A point belongs to a box if it is inside the box grown by ``tol_m``;
        otherwise to the patch under it if within ``tol_m`` of the table top.
        """
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pid = np.full(P.shape[0], -1, dtype=np.int32)
        top = np.abs(P[:, 2] - self.table_z_m) <= tol_m
        pi = self._patch_index(P[:, 0], P[:, 1]).astype(np.int32)
        pid[top] = pi[top]
        n = len(self.patches)
        for j, b in enumerate(self.boxes):
            cx, cy = b.center_xy_m
            sx, sy, sz = b.size_m
            inside = ((np.abs(P[:, 0] - cx) <= sx / 2 + tol_m) & (np.abs(P[:, 1] - cy) <= sy / 2 + tol_m)
                      & (P[:, 2] >= self.table_z_m - tol_m) & (P[:, 2] <= self.table_z_m + sz + tol_m))
            pid[inside] = n + j
        items = [(p.class_index, p.mu) for p in self.patches] + [(b.class_index, b.mu) for b in self.boxes]
        cls_of = np.array([c for c, _ in items] + [-1], dtype=np.int32)
        mu_of = np.array([m for _, m in items] + [np.nan])
        return {"class_index": cls_of[pid], "mu": mu_of[pid], "patch_id": pid}

    # ---------------------------------------------------------------- views

    def views(self, n: int = 10, *, radius_m: float = 0.45, height_m: float = 0.65, seed: int | None = None) -> list[np.ndarray]:
        """``n`` camera-to-world poses on a jittered ring around the table, each looking at a point near its centre."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        rng = np.random.default_rng([self.seed if seed is None else seed, 3])
        c = self.center_m
        out = []
        for i in range(n):
            a = 2 * math.pi * i / n + rng.uniform(-0.15, 0.15)
            r = radius_m * rng.uniform(0.85, 1.15)
            h = height_m * rng.uniform(0.85, 1.15)
            eye = c + np.array([r * math.cos(a), r * math.sin(a), h])
            target = c + np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), 0.0])
            out.append(look_at(eye, target))
        return out

    def render(self, pose: Any, camera: Camera | None = None, view_index: int = 0) -> Render:
        """Render color, noisy depth, true labels and patch ids from camera-to-world ``pose``."""
        import open3d as o3d

        o3c = o3d.core
        cam = camera or Camera.default()
        T_wc = np.asarray(pose, dtype=np.float64)
        if T_wc.shape != (4, 4):
            raise ValueError(f"pose must be 4x4, got {T_wc.shape}")
        T_cw = np.linalg.inv(T_wc)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3c.Tensor(np.asarray(cam.intrinsics, dtype=np.float64)), o3c.Tensor(T_cw), cam.width, cam.height)
        ans = self._rc.cast_rays(rays)
        t = ans["t_hit"].numpy()
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        nrm = ans["primitive_normals"].numpy()
        r = rays.numpy()
        hit = np.isfinite(t)
        ts = np.where(hit, t, 0.0)
        P = r[..., :3] + ts[..., None] * r[..., 3:]
        H, W = t.shape
        n_p = len(self.patches)
        pid = np.full((H, W), -1, dtype=np.int16)
        on_table = hit & (gid == self._table_gid)
        pidx = self._patch_index(P[..., 0], P[..., 1])
        # side faces of the slab sit on the boundary x/y: clamp them into the nearest patch
        x0, x1, y0, y1 = self.extent_m
        eps = 1e-6
        pidx_c = self._patch_index(np.clip(P[..., 0], x0 + eps, x1 - eps), np.clip(P[..., 1], y0 + eps, y1 - eps))
        pid[on_table] = np.where(pidx[on_table] >= 0, pidx[on_table], pidx_c[on_table])
        for g, j in self._box_gid.items():
            pid[hit & (gid == g)] = n_p + j
        cls_of = np.array([p.class_index for p in self.patches] + [b.class_index for b in self.boxes], dtype=np.int64)
        labels = np.full((H, W), UNKNOWN_LABEL, dtype=np.uint8)
        ok = pid >= 0
        labels[ok] = cls_of[pid[ok]].astype(np.uint8)
        rng = np.random.default_rng([self.seed, 100 + int(view_index)])
        depth_true = np.where(hit, t, 0.0).astype(np.float32)
        if self.depth_noise:
            sigma = 0.0012 + 0.0019 * (depth_true - 0.4) ** 2
            depth = np.where(hit, depth_true + rng.normal(size=(H, W)) * sigma, 0.0).astype(np.float32)
        else:
            depth = depth_true.copy()
        # colour: base * texture * shading + noise
        base = np.zeros((H, W, 3), dtype=np.float32)
        base[ok] = self._base_rgb[cls_of[pid[ok]]]
        tex = 1.0 + 0.08 * np.sin(P[..., 0] * 97.0 + 3.0 * np.sin(P[..., 1] * 61.0)) * np.cos(P[..., 1] * 83.0)
        light = np.array([0.3, -0.4, 0.87])
        light /= np.linalg.norm(light)
        shade = 0.45 + 0.55 * np.clip(np.abs(nrm @ light), 0.0, 1.0)
        col = base * (tex * shade)[..., None] + rng.normal(scale=3.0, size=(H, W, 3))
        color = np.where(ok[..., None], np.clip(col, 0, 255), 0).astype(np.uint8)
        return Render(color=color, depth=depth, depth_true=depth_true, labels=labels, patch_id=pid,
                      pose=T_wc.copy(), intrinsics=np.asarray(cam.intrinsics, dtype=np.float64).copy(),
                      view_index=int(view_index))


def segment_mask(render: Render, item_index: int, erode_px: int = 1) -> np.ndarray:
    """Boolean image mask of one patch/box in a render: a stand-in for an appearance
    segment (the seed's FastSAM step), eroded by ``erode_px`` pixels so that it does
    not bleed over the item's edges. Use with ``SemanticMap.select_mask``."""
    m = render.patch_id == int(item_index)
    if erode_px > 0 and m.any():
        import cv2

        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        m = cv2.erode(m.astype(np.uint8), k).astype(bool)
    return m


def write_synthetic_folder(out_dir: str | Path, scene: TableScene, poses: Sequence[np.ndarray], *,
                           camera: Camera | None = None, segnet: Any = None, probabilities: bool = False,
                           overwrite: bool = False) -> Path:
    """Render ``poses`` and write them in the map's folder format (``estimator.map.io``).

    Labels come from ``segnet.predict`` (or the truth when ``segnet`` is None);
    with ``probabilities`` the network's per-pixel probabilities are written as
    ``.npy`` instead. The truth (patches, boxes) goes to ``truth.json``.
    """
    import json

    from estimator.map.io import FolderWriter

    cam = camera or Camera.default()
    w = FolderWriter(out_dir, scene.class_names, overwrite=overwrite)
    for i, pose in enumerate(poses):
        r = scene.render(pose, cam, view_index=i)
        if segnet is None:
            sem = r.labels
        elif probabilities:
            sem = segnet.predict_probs(r)
        else:
            sem = segnet.predict(r)
        w.add(r.color, r.depth, r.intrinsics, r.pose, sem)
    path = w.close()
    truth = {"patches": [vars(p) for p in scene.patches], "boxes": [
        {**vars(b), "center_xy_m": list(b.center_xy_m), "size_m": list(b.size_m)} for b in scene.boxes],
        "table_z_m": scene.table_z_m}
    (path / "truth.json").write_text(json.dumps(truth, indent=2))
    return path


# ----------------------------------------------------------------------------- which scene made a map

#: the file beside ``map.json`` (or a frame folder's ``frames.json``) naming the mock scene the
#: map was made from, so the mock cell (:class:`mock_hw.rig.MockRig`) can lay out the same table
SCENE_RECORD = "scene.json"
_RECORD_FORMAT = "feelit-mock-scene"


def _rect(p: Patch) -> list[float]:
    return [p.x_min_m, p.x_max_m, p.y_min_m, p.y_max_m]


def _record(table_name: str, seed: int, center_xy_m: Sequence[float], table_z_m: float, patches: Sequence[Patch],
            boxes: Sequence[Box]) -> dict[str, Any]:
    return {"format": _RECORD_FORMAT, "version": 1, "table": str(table_name), "seed": int(seed),
            "center_xy_m": [float(center_xy_m[0]), float(center_xy_m[1])], "table_z_m": float(table_z_m),
            "patches": [{"name": p.name, "class": p.class_name, "mu": float(p.mu), "rect_m": _rect(p)}
                        for p in patches],
            "boxes": [{"name": b.name, "class": b.class_name, "mu": float(b.mu),
                       "center_xy_m": [float(v) for v in b.center_xy_m], "size_m": [float(v) for v in b.size_m]}
                      for b in boxes]}


def scene_record(scene: "TableScene") -> dict[str, Any]:
    """What made ``scene``, JSON-ready: the table's name, the seed, the placement (m, world = robot
    base frame) and every patch and box with its true class and ``mu`` (the contact world needs
    nothing else: :func:`record_world_patches`)."""
    return _record(getattr(scene.table, "name", ""), scene.seed, scene.center_xy_m, scene.table_z_m,
                   scene.patches, scene.boxes)


def demo_scene_record(table: Any, seed: int, center_xy_m: Sequence[float] = (0.0, 0.0)) -> dict[str, Any]:
    """The record of ``TableScene(table, seed=seed, center_xy_m=...)`` (the demo's table with its
    default patches and boxes), without building the scene (no open3d)."""
    c = (float(center_xy_m[0]), float(center_xy_m[1]))
    return _record(getattr(table, "name", ""), seed, c, 0.0, default_patches(table, seed=seed, center_xy_m=c),
                   default_boxes(table, seed=seed, center_xy_m=c))


def write_scene_record(directory: str | Path, record: dict[str, Any]) -> Path:
    """Write ``record`` as ``directory/scene.json``; returns the path."""
    import json

    path = Path(directory) / SCENE_RECORD
    path.write_text(json.dumps(record, indent=1))
    return path


def _numbers(v: Any, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          and math.isfinite(x) for x in v):
        raise ValueError(f"{where} must be {n} finite numbers")
    return [float(x) for x in v]


def read_scene_record(directory: str | Path) -> dict[str, Any] | None:
    """The checked ``scene.json`` of a map or frame folder, or None when it has none.

    ``ValueError`` naming the file and the field for a malformed record (rectangles empty,
    ``mu`` not a finite number in [0, 2], unknown format)."""
    import json

    path = Path(directory) / SCENE_RECORD
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"{path}: not a readable JSON scene record ({e})") from None
    if not isinstance(rec, dict) or rec.get("format") != _RECORD_FORMAT:
        raise ValueError(f"{path}: format must be {_RECORD_FORMAT!r}")
    for key in ("seed", "table_z_m", "patches", "boxes", "center_xy_m"):
        if key not in rec:
            raise ValueError(f"{path}: no {key!r}")
    if not isinstance(rec["seed"], int) or isinstance(rec["seed"], bool):
        raise ValueError(f"{path}: seed must be an integer")
    _numbers(rec["center_xy_m"], 2, f"{path}: center_xy_m")
    _numbers([rec["table_z_m"]], 1, f"{path}: table_z_m")
    for key in ("patches", "boxes"):
        items = rec[key]
        if not isinstance(items, list) or len(items) > 1000:
            raise ValueError(f"{path}: {key} must be a list (at most 1000)")
        for i, it in enumerate(items):
            where = f"{path}: {key}[{i}]"
            if not isinstance(it, dict) or not isinstance(it.get("name"), str):
                raise ValueError(f"{where} must be an object with a name")
            (mu,) = _numbers([it.get("mu")], 1, f"{where}.mu")
            if not 0.0 <= mu <= 2.0:
                raise ValueError(f"{where}.mu must be in [0, 2], got {mu}")
            if key == "patches":
                x0, x1, y0, y1 = _numbers(it.get("rect_m"), 4, f"{where}.rect_m")
                if not (x0 < x1 and y0 < y1):
                    raise ValueError(f"{where}.rect_m is empty")
            else:
                _numbers(it.get("center_xy_m"), 2, f"{where}.center_xy_m")
                if min(_numbers(it.get("size_m"), 3, f"{where}.size_m")) <= 0:
                    raise ValueError(f"{where}.size_m must be positive")
    if not rec["patches"]:
        raise ValueError(f"{path}: patches is empty")
    return rec


def record_world_patches(record: dict[str, Any], kinetic_ratio: float = 0.8, include_boxes: bool = True) -> list[Any]:
    """A scene record's materials as ``mock_hw.world.Patch`` rectangles (static ``mu`` as recorded,
    kinetic ``kinetic_ratio * mu``; box tops as raised patches, listed last so they win)."""
    from mock_hw.world import Patch as WorldPatch

    out = [WorldPatch(*p["rect_m"], p["mu"], kinetic_ratio * p["mu"], p["name"]) for p in record["patches"]]
    if include_boxes:
        for b in record["boxes"]:
            (cx, cy), (sx, sy, sz) = b["center_xy_m"], b["size_m"]
            out.append(WorldPatch(cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2, b["mu"], kinetic_ratio * b["mu"],
                                  b["name"], height_m=sz))
    return out


def describe_record(record: dict[str, Any] | None) -> str:
    """One phrase: ``mock scene seed 1 (friction, 8 patches, 3 boxes, centre 0.00, 0.00 m)``."""
    if record is None:
        return "no mock scene"
    cx, cy = record["center_xy_m"]
    return (f"mock scene seed {record['seed']} ({record.get('table') or 'table'}, {len(record['patches'])} patches, "
            f"{len(record['boxes'])} boxes, centre {cx:.2f}, {cy:.2f} m)")


def record_mismatch(map_record: dict[str, Any] | None, cell_record: dict[str, Any] | None) -> str | None:
    """Why a map (made from ``map_record``; None: not from a mock scene) and a mock cell laid out as
    ``cell_record`` (None: the uniform default surface) disagree, in one phrase; None if they agree
    (same patches and boxes, rectangles and ``mu`` within 1e-9)."""
    if map_record is None and cell_record is None:
        return ("the map records no mock scene and the mock cell is a uniform surface (mu_s 0.50, mu_k 0.40): "
                "its touches measure that, not the map's materials")
    if map_record is None:
        return f"the map records no mock scene (not made in the mock cell); the mock cell is {describe_record(cell_record)}"
    if cell_record is None:
        return (f"the map was made from {describe_record(map_record)}; the mock cell is a uniform surface "
                "(mu_s 0.50, mu_k 0.40)")

    def items(r: dict[str, Any]) -> list[tuple[str, tuple[float, ...]]]:
        return ([(p["name"], (p["mu"], *p["rect_m"])) for p in r["patches"]]
                + [(b["name"], (b["mu"], *b["center_xy_m"], *b["size_m"])) for b in r["boxes"]])

    a, b = items(map_record), items(cell_record)
    same = (len(a) == len(b) and abs(map_record["table_z_m"] - cell_record["table_z_m"]) <= 1e-9
            and all(na == nb and np.allclose(va, vb, rtol=0.0, atol=1e-9) for (na, va), (nb, vb) in zip(a, b)))
    if same:
        return None
    d_map, d_cell = describe_record(map_record), describe_record(cell_record)
    why = " (the same description, but the patches or their friction differ)" if d_map == d_cell else ""
    return f"the map was made from {d_map}; the mock cell is {d_cell}{why}"


# ----------------------------------------------------------------------------- reporting for the demo


@dataclass(frozen=True)
class PatchReport:
    """Truth and map belief over one patch's surface voxels (see :func:`evaluate_map`).

    ``vision_class``/``posterior_class``: majority argmax over the patch's voxels
    from camera evidence only / with touches; ``mean_mu``/``sd_mu``: the voxels'
    posterior predictive mean and sd of the property, averaged over the patch;
    ``center_*``: the belief at the voxel under the patch centre (where a probe
    aimed at the centre touches); ``*_accuracy``: fraction of the patch's voxels
    whose argmax is the true class; ``uncertainty``: 1 - mean max class
    probability (posterior); ``touched_fraction``: voxels with touch evidence.
    """

    index: int
    name: str
    true_class: str
    true_mu: float
    n_voxels: int
    vision_class: str
    posterior_class: str
    mean_mu: float
    sd_mu: float
    center_m: tuple[float, float, float]
    center_class: str
    center_mean_mu: float
    center_sd_mu: float
    center_prob_below: float
    vision_accuracy: float
    posterior_accuracy: float
    uncertainty: float
    touched_fraction: float


@dataclass(frozen=True)
class MapEvaluation:
    """Per-patch reports plus accuracy over every surface voxel with a known truth."""

    patches: list[PatchReport]
    n_voxels: int
    vision_accuracy: float
    posterior_accuracy: float
    threshold: float


def evaluate_map(scene: TableScene, smap: Any, threshold: float = 0.25, tol_m: float = 0.006) -> MapEvaluation:
    """Compare an ``estimator.map.SemanticMap`` with the scene's truth.

    Surface voxels are assigned to a patch or box by :meth:`TableScene.truth_at`
    (``tol_m``: 0.6 voxel of 1 cm). Accuracies count voxels whose argmax class
    equals the truth, from vision alone and with touches.
    """
    names = scene.class_names
    pts, post = smap.surface_query(threshold)
    vis = smap.query_voxels(smap.surface_voxels(), threshold, use_touches=False)
    truth = scene.truth_at(pts, tol_m=tol_m)
    known = truth["class_index"] >= 0
    tc = truth["class_index"]
    reports = []
    centers = np.array([[*p.center_m, scene.table_z_m] for p in scene.patches])
    cq = smap.query(centers, threshold)
    k = len(names)
    for i, p in enumerate(scene.patches):
        sel = truth["patch_id"] == i
        n = int(sel.sum())
        if n:
            vcls = names[int(np.bincount(vis.argmax[sel], minlength=k).argmax())]
            pcls = names[int(np.bincount(post.argmax[sel], minlength=k).argmax())]
            mean_mu, sd_mu = float(post.mean[sel].mean()), float(post.sd[sel].mean())
            vacc = float(np.mean(vis.argmax[sel] == p.class_index))
            pacc = float(np.mean(post.argmax[sel] == p.class_index))
            unc = float(1.0 - post.class_probs[sel].max(axis=1).mean())
            tf = float(post.touched[sel].mean())
        else:
            vcls = pcls = "unobserved"
            mean_mu = sd_mu = vacc = pacc = float("nan")
            unc, tf = 1.0, 0.0
        reports.append(PatchReport(
            index=i, name=p.name, true_class=p.class_name, true_mu=p.mu, n_voxels=n,
            vision_class=vcls, posterior_class=pcls, mean_mu=mean_mu, sd_mu=sd_mu,
            center_m=tuple(float(x) for x in centers[i]), center_class=names[int(cq.argmax[i])],
            center_mean_mu=float(cq.mean[i]), center_sd_mu=float(cq.sd[i]),
            center_prob_below=float(cq.prob_below[i]), vision_accuracy=vacc, posterior_accuracy=pacc,
            uncertainty=unc, touched_fraction=tf))
    nk = int(known.sum())
    return MapEvaluation(
        patches=reports, n_voxels=nk,
        vision_accuracy=float(np.mean(vis.argmax[known] == tc[known])) if nk else float("nan"),
        posterior_accuracy=float(np.mean(post.argmax[known] == tc[known])) if nk else float("nan"),
        threshold=float(threshold))
