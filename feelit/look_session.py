"""``feelit look`` (:func:`register`) and its moving mode: viewpoints over the table, guarded moves, a frame at rest at each,
segmented and integrated into the semantic map, everything in the session log.

Viewpoints (:class:`View`, base frame, m): generated over the table region
(:func:`generate_views`: ``n`` cameras on a ring around the region's centre at ``distance_m``
from the point each looks at, tilted ``tilt_deg`` from the vertical, the look-at points spread
over the inner part of the region so the views together cover it), or read from a TOML file
(:func:`load_views`)::

    [[view]]
    tcp_pose = [0.45, -0.35, 0.62, 2.4, 0.3, 0.1]   # the TCP, UR pose (m, rotation vector rad)
    [[view]]
    eye_m = [0.1, 0.4, 0.6]                          # or: where the camera is ...
    target_m = [0.0, 0.0, 0.0]                       # ... and the point it looks at

Each view's TCP pose is ``T_base_camera @ inv(T_tool_camera)``; :func:`check_views` refuses a
view whose TCP leaves the probe config's workspace box or whose camera comes closer than
``min_clearance_m`` to the table plane.

The motion is :func:`probe.routine.run_moves`: the probe's own monitor (forces, stale streams,
overrun, safety mode, workspace box, time limit, stop signals) watches every ``moveL``; at each
view, at rest, the first camera frame received ``settle_s`` after arriving is kept (a triggered
mock camera renders it then). Afterwards each kept frame's pose is ``T_base_tool(t_frame) @
T_tool_camera`` (``t_frame`` = its host receive time less the camera latency, the arm pose
interpolated from the state stream by :class:`feelit.look.PoseHistory`), it is segmented,
logged (:func:`feelit.look.log_frame`: colour, depth, info, labels, ``/tf`` base -> camera) and
integrated into the map.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from drivers.camera import pose_matrix

from .regions import add_config_arguments

__all__ = ["View", "generate_views", "load_views", "check_views", "format_views", "LookOutcome", "run_look",
           "segmenter_identity", "ur_pose", "views_metadata", "LabelsOnly", "register",
           "add_view_arguments"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class View:
    """One viewpoint: the TCP pose that puts the camera there (base frame, 4x4, m), the camera pose
    (camera-to-base, optical frame: x right, y down, z forward) and the point it looks at (m; None
    for a ``tcp_pose`` view of a file)."""

    index: int
    T_base_tool: np.ndarray
    T_base_camera: np.ndarray
    target_m: tuple[float, float, float] | None = None


def ur_pose(T: np.ndarray) -> tuple[float, ...]:
    """A 4x4 pose as a UR pose ``(x, y, z, rx, ry, rz)`` (m, rotation vector rad)."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=np.float64)
    return (*map(float, T[:3, 3]), *map(float, Rotation.from_matrix(T[:3, :3]).as_rotvec()))


def _view(index: int, T_base_camera: np.ndarray, T_tool_camera: np.ndarray, target: Any = None) -> View:
    T_bt = T_base_camera @ np.linalg.inv(np.asarray(T_tool_camera, dtype=np.float64))
    return View(index, T_bt, T_base_camera, None if target is None else tuple(float(v) for v in target))


def generate_views(region_m: Sequence[float], table_z_m: float, T_tool_camera: np.ndarray, n: int, *,
                   distance_m: float = 0.75, tilt_deg: float = 35.0, spread: float = 0.35) -> list[View]:
    """``n`` views of the table rectangle ``region_m`` = ``(x0, y0, x1, y1)`` at height ``table_z_m``.

    View ``k`` looks at ``centre + spread * half-extent * (cos a_k, sin a_k)`` (``a_k = 2 pi k / n``)
    from ``distance_m`` away, tilted ``tilt_deg`` from the vertical outwards (the camera outside
    that point, looking in and down), the image's up pointing away from the region's centre. The
    demo's ring of views (``mock_hw.scene.TableScene.views``: 0.45 m out, 0.65 m up) is about
    ``distance_m`` 0.79, ``tilt_deg`` 35.
    """
    from mock_hw.scene import look_at

    if n < 1:
        raise ValueError(f"--views must be a positive integer, got {n}")
    x0, y0, x1, y1 = (float(v) for v in region_m)
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"--region {list(region_m)}: needs x0 < x1 and y0 < y1 (base frame, m)")
    if not (0.1 <= distance_m <= 2.0):
        raise ValueError(f"--view-distance must be in [0.1, 2] m, got {distance_m}")
    if not (0.0 <= tilt_deg <= 70.0):
        raise ValueError(f"--view-tilt-deg must be in [0, 70], got {tilt_deg}")
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, float(table_z_m)])
    half = np.array([(x1 - x0) / 2, (y1 - y0) / 2])
    t = math.radians(tilt_deg)
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        d = np.array([math.cos(a), math.sin(a)])
        target = c.copy()
        target[:2] += spread * half * d if n > 1 else 0.0
        eye = target + distance_m * np.array([math.sin(t) * d[0], math.sin(t) * d[1], math.cos(t)])
        # straight down has no azimuth: the image's y (down) then points at -d, the same as a tilted view
        up = (0.0, 0.0, 1.0) if tilt_deg >= 1.0 else (float(d[0]), float(d[1]), 0.0)
        out.append(_view(k, look_at(eye, target, up), T_tool_camera, target))
    return out


def _vec3(v: Any, where: str) -> np.ndarray:
    if not isinstance(v, list) or len(v) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          and math.isfinite(x) for x in v):
        raise ValueError(f"{where} must be 3 finite numbers (m)")
    return np.asarray(v, dtype=np.float64)


def load_views(path: str | Path, T_tool_camera: np.ndarray) -> list[View]:
    """The ``[[view]]`` entries of a TOML file (see the module docstring); one-line ``ValueError``
    naming the file, the entry and the field otherwise."""
    from estimator import textio
    from mock_hw.scene import look_at

    p = Path(path)
    data = textio.load_toml(p, "views file")
    if set(data) - {"view"}:
        raise ValueError(f"views file {p}: unknown top-level key(s) {sorted(set(data) - {'view'})}; expected "
                         "[[view]] tables")
    rows = data.get("view")
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"views file {p}: no [[view]] entries")
    if len(rows) > 200:
        raise ValueError(f"views file {p}: {len(rows)} views (at most 200)")
    out = []
    for i, row in enumerate(rows):
        where = f"views file {p}: view #{i + 1}"
        if not isinstance(row, dict):
            raise ValueError(f"{where} is not a table")
        keys = set(row)
        if keys == {"tcp_pose"}:
            v = row["tcp_pose"]
            if not isinstance(v, list) or len(v) != 6 or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
                raise ValueError(f"{where}: tcp_pose must be 6 finite numbers (x, y, z m, rx, ry, rz rad)")
            T_bt = pose_matrix(tuple(float(x) for x in v))
            out.append(View(i, T_bt, T_bt @ np.asarray(T_tool_camera, dtype=np.float64)))
        elif keys == {"eye_m", "target_m"}:
            eye, target = _vec3(row["eye_m"], f"{where}: eye_m"), _vec3(row["target_m"], f"{where}: target_m")
            try:
                T_bc = look_at(eye, target)
            except ValueError as e:
                raise ValueError(f"{where}: {e} (the camera must not look straight down from eye_m: offset it)") \
                    from None
            out.append(_view(i, T_bc, T_tool_camera, target))
        else:
            raise ValueError(f"{where}: expected tcp_pose = [6 numbers], or eye_m and target_m; got keys "
                             f"{sorted(keys)}")
    return out


def check_views(views: Sequence[View], cfg: Any, table_z_m: float, min_clearance_m: float = 0.15) -> None:
    """Every view's TCP inside the probe config's workspace box and its camera at least
    ``min_clearance_m`` above the table plane; ``ValueError`` naming the first view that is not.
    (``moveL`` is straight, and the box convex: a path between two poses inside stays inside.)"""
    lo, hi = np.asarray(cfg.safety.workspace_min_m), np.asarray(cfg.safety.workspace_max_m)
    for v in views:
        p = v.T_base_tool[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            raise ValueError(f"view {v.index}: TCP {np.round(p, 3).tolist()} m is outside the workspace box "
                             f"{list(lo)}..{list(hi)} m (lower --view-distance, shrink --region or widen --workspace)")
        z = float(v.T_base_camera[2, 3]) - float(table_z_m)
        if z < min_clearance_m:
            raise ValueError(f"view {v.index}: the camera is {z:.3f} m above the table (at least "
                             f"{min_clearance_m:g} m): raise --view-distance or lower --view-tilt-deg")


def format_views(views: Sequence[View]) -> str:
    """One line per view: the TCP pose (UR) and where the camera is and looks."""
    lines = [f"{'view':<5}{'TCP pose (m, rad)':<54}{'camera at (m)':<26}looks at (m)"]
    for v in views:
        tcp = "[" + ", ".join(f"{x:.3f}" for x in ur_pose(v.T_base_tool)) + "]"
        cam = "[" + ", ".join(f"{x:.3f}" for x in v.T_base_camera[:3, 3]) + "]"
        tgt = "-" if v.target_m is None else "[" + ", ".join(f"{x:.3f}" for x in v.target_m) + "]"
        lines.append(f"{v.index:<5}{tcp:<54}{cam:<26}{tgt}")
    return "\n".join(lines)


def segmenter_identity(spec: str, segmenter: Any) -> dict[str, str]:
    """What labelled the frames, for the session log: the spec, the class, and for an ONNX model the
    SHA-256 of the model and of its sidecar."""
    out = {"spec": str(spec), "class": type(segmenter).__name__ if segmenter is not None else "none"}
    for key, attr in (("model", "model_path"), ("sidecar", "sidecar_path")):
        path = getattr(segmenter, attr, None)
        if path:
            out[key] = str(path)
            out[f"{key}_sha256"] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return out


class LabelsOnly:
    """A segmenter's argmax labels (uint8, 255 = none) in place of its probabilities: the map then
    integrates exactly what ``/camera/labels`` logs, so replay rebuilds it from the log."""

    def __init__(self, seg: Any) -> None:
        self.seg = seg
        self.classes = getattr(seg, "classes", ())

    def predict_probs(self, rgb: np.ndarray, out_size: Any = None) -> np.ndarray | None:
        return None if self.seg is None else self.seg.predict(rgb, out_size=out_size)


@dataclass
class LookOutcome:
    """What :func:`run_look` did: the map frames integrated (camera-to-base poses), the camera frames
    and TCP poses behind them, the motion's abort (None: every view reached) and stop signal."""

    map_frames: list[Any]
    camera_frames: list[Any]
    tool_poses: list[np.ndarray]
    abort: Any = None
    signum: int | None = None

    @property
    def complete(self) -> bool:
        return self.abort is None


def run_look(arm: Any, ft: Any, cam: Any, cfg: Any, views: Sequence[View], T_tool_camera: np.ndarray,
             segmenter: Any, smap: Any, *, slog: Any = None, class_names: Sequence[str] = (),
             settle_s: float = 0.3, latency_s: float = 0.0, clock: Any = None, out: Any = None) -> LookOutcome:
    """Move ``arm`` through ``views`` (guarded: :func:`probe.routine.run_moves`), keep one frame of the
    open camera ``cam`` at rest at each, then segment, log (``slog``) and integrate each into
    ``smap`` (None: no map) with the pose ``T_base_tool(t_frame - latency_s) @ T_tool_camera``.
    The frames taken before an abort are still integrated and logged."""
    from probe.routine import run_moves

    from .look import PoseHistory, frame_for_map, log_frame

    clk = clock if clock is not None else arm.clock
    kept: dict[int, Any] = {}
    asked: set[int] = set()
    trigger = getattr(cam, "trigger", None) if getattr(cam, "rate_hz", None) == 0 else None
    settle_ns = int(settle_s * 1e9)
    lat_ns = int(round(latency_s * 1e9))

    def dwell(k: int, t_rest_ns: int) -> bool:
        if clk.monotonic_ns() < t_rest_ns + settle_ns:
            return False
        if trigger is not None and k not in asked:
            asked.add(k)
            trigger()
        f = cam.latest()
        if f is None or f.host_ns - lat_ns < t_rest_ns + settle_ns:
            return False
        kept[k] = f
        if out is not None:
            print(f"view {k + 1}/{len(views)}: frame {f.seq}", file=out, flush=True)
        return True

    history = PoseHistory().follow(arm)
    try:
        res = run_moves(arm, ft, cfg, [ur_pose(v.T_base_tool) for v in views], dwell=dwell, clock=clk, log=slog,
                        what="view")
        arm.clock.sleep(0.05)  # the state samples just after the last frame reach the history
    finally:
        history.stop()
    outcome = LookOutcome([], [], [], res.abort, res.signum)
    for k in sorted(kept):
        f = kept[k]
        T_bt = history(f.host_ns - lat_ns)
        mf = frame_for_map(f, T_bt, T_tool_camera, segmenter, name=f"view{k}")
        if slog is not None:
            log_frame(slog, f, mf, class_names)
        if smap is not None:
            smap.integrate(mf)
        outcome.map_frames.append(mf)
        outcome.camera_frames.append(f)
        outcome.tool_poses.append(T_bt)
    return outcome


def views_metadata(views: Sequence[View], source: str, settle_s: float, latency_s: float) -> dict[str, str]:
    """The views as the session log's ``look`` metadata record."""
    return {"source": source, "n_views": str(len(views)), "settle_s": repr(settle_s), "latency_s": repr(latency_s),
            "tcp_poses": json.dumps([list(ur_pose(v.T_base_tool)) for v in views]),
            "targets_m": json.dumps([None if v.target_m is None else list(v.target_m) for v in views])}


# ----------------------------------------------------------------------------- the cell

def demo_scene(table: Any, seed: int) -> Any:
    """The demo's table (``feelit demo``'s scene for ``seed``: centred on the base frame's origin)."""
    from mock_hw.scene import TableScene

    return TableScene(table, seed=seed)


def mock_camera_on(arm: Any, scene: Any, size: tuple[int, int] = (320, 240), keep: int = 256) -> Any:
    """The mock camera at the mock's true mounting on ``arm`` (its reported TCP pose), rendering a
    frame on each trigger, on the arm's clock."""
    from mock_hw.camera import MockCamera
    from mock_hw.scene import Camera as SceneCamera

    from .calibrate_cmd import MOCK_T_TOOL_CAMERA

    return MockCamera(scene, lambda: arm.state().tcp_pose, pose_matrix(MOCK_T_TOOL_CAMERA),
                      camera=SceneCamera.default(*size), rate_hz=0, clock=arm.clock, address="mock",
                      keep_truth=keep)


def parse_region(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    try:
        v = [float(x) for x in str(text).split(",")]
    except ValueError:
        v = []
    if len(v) != 4 or not all(math.isfinite(x) for x in v):
        raise ValueError(f"--region {text!r}: expected four numbers X0,Y0,X1,Y1 (base frame, m)")
    return (v[0], v[1], v[2], v[3])


def views_for(args: Any, cfg: Any, T_tool_camera: np.ndarray, scene: Any = None) -> tuple[list[View], str, float]:
    """The views ``args`` ask for (``--views N`` over ``--region``, or ``--views-file``), checked
    against the workspace box: ``(views, source, table_z_m)``. The region defaults to the mock
    scene's table (with a scene) or the workspace box's footprint."""
    table_z = float(args.table_z) if args.table_z is not None else (scene.table_z_m if scene is not None else 0.0)
    if args.views_file:
        views, source = load_views(args.views_file, T_tool_camera), f"file {args.views_file}"
    else:
        region = parse_region(args.region)
        if region is None:
            if scene is not None:
                x0, x1, y0, y1 = scene.extent_m
                region = (x0, y0, x1, y1)
            else:
                lo, hi = cfg.safety.workspace_min_m, cfg.safety.workspace_max_m
                region = (lo[0], lo[1], hi[0], hi[1])
        views = generate_views(region, table_z, T_tool_camera, int(args.views), distance_m=args.view_distance,
                               tilt_deg=args.view_tilt_deg)
        source = f"generated over {[round(v, 3) for v in region]} m at z {table_z:g} m"
    check_views(views, cfg, table_z)
    return views, source, table_z


def mock_host(robot: str) -> str | None:
    """``mock`` -> None (the default loopback address), ``mock:HOST`` -> HOST; else ValueError."""
    kind, _, host = str(robot).partition(":")
    if kind != "mock":
        raise ValueError(f"--robot {robot!r}: expected mock or mock:HOST")
    return host or None


def confirm(question: str, yes: bool) -> bool:
    """``--yes``, or y/yes typed on a terminal; no terminal and no ``--yes`` is a ValueError."""
    import sys

    if yes:
        return True
    if not sys.stdin.isatty():
        raise ValueError("no terminal to confirm on: pass --yes to move the arm without asking")
    try:
        return input(f"{question} [y/N] ").strip().lower() in ("y", "yes")
    except EOFError:
        return False


def look_views_cmd(args: Any) -> int:
    """``feelit look --views N | --views-file FILE``: the arm moves; frames, map and log (see the module)."""
    import contextlib
    import sys
    import time

    from estimator.map import SemanticMap
    from estimator.map.io import FolderWriter
    from estimator.table import MaterialTable
    from logs import SessionLog
    from perception.calib_file import read_calibration
    from perception.segment import labels_from_probs, parse_segmenter_spec
    from probe.answer import table_metadata
    from probe.replay.map_rebuild import add_look_metadata

    from .look import _segmenter, _seed, open_any_camera
    from .cell import check_log_dir as _check_log_dir, config_from_args, format_relaxed, hardware
    from .guard import controller_ceiling
    from .session_log import StreamRecorder, routine_log, static_transforms

    mock = args.robot.split(":")[0] == "mock"
    if (args.camera.split(":")[0] == "mock") != mock:
        raise ValueError("the mock camera rides only the mock arm: use --camera mock --robot mock together")
    if args.segmenter != "none":
        parse_segmenter_spec(args.segmenter)
    if not args.out and not args.map_out and not args.dry_run:
        raise ValueError("--views: write the map (--map-out DIR), the frames (--out DIR) or both")
    for flag, d in (("--out", args.out), ("--map-out", args.map_out)):
        if d and Path(d).exists() and any(Path(d).iterdir()) and not args.overwrite:
            raise ValueError(f"{flag} {d} is not empty (pass --overwrite or another folder)")
    if not (0.0 <= args.settle <= 10.0):
        raise ValueError(f"--settle must be in [0, 10] s, got {args.settle}")
    table = MaterialTable.builtin(args.table)
    cal = read_calibration(args.calib)
    T_tc = cal.T_tool_camera
    try:
        latency_s = float(args.latency_ms) / 1e3
    except ValueError:
        raise ValueError(f"--latency-ms must be a number, got {args.latency_ms!r}") from None
    cfg, relaxed = config_from_args(args, mock, args.mock_speed)
    scene = record = None
    if mock:
        from mock_hw.scene import scene_record

        host = mock_host(args.robot)
        scene = demo_scene(table, _seed(args.seed))
        record = scene_record(scene)
    else:
        from drivers.ur import parse_ur_spec

        host = parse_ur_spec(args.robot)
        if args.ft is None:
            raise ValueError("--ft SPEC: the safety monitor watches the force-torque sensor while the arm moves")
    views, source, table_z = views_for(args, cfg, T_tc, scene)
    print(f"{len(views)} views ({source}), camera mounting from {args.calib}:")
    print(format_views(views))
    if format_relaxed(relaxed):
        print(format_relaxed(relaxed))
    if args.dry_run:
        print("dry run: the views are inside the workspace box and above the table; nothing connected, nothing moved")
        return 0
    if not confirm(f"move the arm through {len(views)} views?", args.yes):
        print("cancelled: nothing moved")
        return 0
    log_path = Path(args.log) if args.log else Path("runs") / time.strftime("look-%Y%m%d-%H%M%S.mcap")
    if log_path.suffix != ".mcap":
        raise ValueError(f"--log {log_path}: the session log's name must end in .mcap")
    _check_log_dir(log_path)
    log_path.parent.mkdir(exist_ok=True)
    world = None
    if mock:
        from .cell import mock_world

        world = mock_world(str(record["seed"]), table, None)
    meta = {"session": {"command": "feelit look", "argv": json.dumps(sys.argv), "camera": args.camera,
                        "robot": args.robot, "mock": str(mock)},
            "look": views_metadata(views, source, args.settle, latency_s),
            "camera_calibration": {"file": str(args.calib),
                                   "T_tool_camera": " ".join(f"{v:.9g}" for v in np.asarray(T_tc).reshape(-1))},
            "probe_config": {"json": cfg.to_json()},
            "mock_relaxation": {k: repr(v) for k, v in relaxed.items()} or {"none": ""},
            "material_table": table_metadata(table)}
    if record is not None:
        meta["mock_scene"] = {"cell": json.dumps(record)}
    smap = SemanticMap(table) if args.map_out else None
    if smap is not None:
        meta["map_config"] = {"json": json.dumps(dataclasses.asdict(smap.config))}
    with contextlib.ExitStack() as stack:
        arm, ft, clock, rig = stack.enter_context(hardware(
            mock=mock, robot=host, ft_spec=args.ft,
            mock_speed=args.mock_speed, world=world, ft_stale_s=cfg.safety.ft_stale_s,
            controller_force_ceiling_n=controller_ceiling(cfg), rt_priority=int(cfg.safety.rt_priority)))
        arm.check_ready()
        cam = mock_camera_on(arm, scene, _mock_size(args.camera), keep=len(views) + 8) if mock \
            else open_any_camera(args.camera)
        seg = _segmenter(args.segmenter, table, cam)
        meta["segmenter"] = segmenter_identity(args.segmenter, seg)
        slog = stack.enter_context(SessionLog(log_path, overwrite=args.overwrite, metadata=meta))
        slog.add_file(args.calib)
        if args.views_file:
            slog.add_file(args.views_file)
        side = getattr(seg, "sidecar_path", None)
        if side:
            slog.add_file(side)
        slog.add_device_info(arm.info, "arm")
        slog.add_device_info(ft.info, "ft")
        static = static_transforms(clock.monotonic_ns(), sensor_rotvec_rad=cfg.tool.sensor_rotvec_rad,
                                   sensor_frame=cfg.tool.sensor_frame, camera_in_tool=ur_pose(T_tc))
        stack.enter_context(cam)
        slog.add_device_info(cam.info.device, "camera")
        with StreamRecorder(slog, arm, ft, static=static):
            outcome = run_look(arm, ft, cam, cfg, views, T_tc, LabelsOnly(seg), smap, slog=routine_log(slog),
                               class_names=table.names, settle_s=args.settle, latency_s=latency_s, clock=clock,
                               out=sys.stdout)
        add_look_metadata(slog, outcome.camera_frames, outcome.map_frames, smap)  # what `feelit replay` rebuilds
        if outcome.abort is not None:
            slog.add_metadata("feelit.session_end", {"reason": f"{outcome.abort.kind}: {outcome.abort.detail}"})
    n = len(outcome.map_frames)
    if args.out and n:
        w = FolderWriter(args.out, table.names, overwrite=args.overwrite)
        for f in outcome.map_frames:
            sem = f.semantics
            if sem is not None and np.ndim(sem) == 3:
                sem = labels_from_probs(sem)
            w.add(f.color, f.depth, f.intrinsics, f.pose, sem)
        print(f"frames: {w.close()}")
    if smap is not None and n:
        save_map(smap, args.map_out, record)
        print(f"map:    {args.map_out} ({n} frames, {len(smap.surface_voxels())} surface voxels)")
    print(f"log:    {log_path}")
    if outcome.abort is not None:
        print(f"stopped after {n} of {len(views)} views: {outcome.abort.kind}: {outcome.abort.detail}", file=sys.stderr)
        return 130 if outcome.signum is not None else 4
    return 0


def save_map(smap: Any, directory: str | Path, record: dict[str, Any] | None) -> Path:
    """Save the map, and the mock scene it was made from beside it (``scene.json``) when there is one."""
    d = smap.save(directory)
    if record is not None:
        from mock_hw.scene import write_scene_record

        write_scene_record(d, record)
    return d


def _mock_size(spec: str) -> tuple[int, int]:
    from mock_hw.camera import parse_mock_options

    return parse_mock_options(spec.partition(":")[2]).get("size", (320, 240))


# ----------------------------------------------------------------------------- the command

def register(subparsers: Any) -> None:
    """``feelit look``: capture map frames (camera + arm pose + calibration + segmenter) into a frame folder."""
    p = subparsers.add_parser(
        "look", help="map the table: move the arm through viewpoints (or follow freedrive), segment and integrate "
                     "each frame, save the map and the frames",
        description="With --views N or --views-file: moves the arm through viewpoints over the table (guarded by the "
                    "probe's safety monitor; --dry-run prints them, workspace-checked; confirmation as for probing), "
                    "takes one frame at rest at each, poses T_base_tool(t_frame) x T_tool_camera from --calib, "
                    "semantics from --segmenter, integrates them into a map (--map-out) and logs everything. "
                    "Without: captures --frames frames while the operator moves the arm (freedrive; on the mock a "
                    "path over the table) into a frame folder for 'feelit map build'.")
    p.add_argument("--camera", required=True, metavar="SPEC", help="realsense[:SERIAL], rsbag:FILE, folder:DIR or mock[:...]")
    p.add_argument("--robot", required=True, metavar="ur:HOST|mock[:HOST]",
                   help="the arm carrying the camera (mock: the mock UR through ur_rtde, on a loopback HOST)")
    p.add_argument("--calib", required=True, metavar="camera.toml", help="from 'feelit calibrate-hand-eye'")
    add_view_arguments(p)
    p.add_argument("--segmenter", default="none", metavar="SPEC",
                   help="onnx:MODEL.onnx[,SIDECAR.toml], segnet or truth (mock camera only), or none [none]")
    p.add_argument("--table", default="friction", help="material table (class names and order) [friction]")
    p.add_argument("--frames", default="10", help="frames to capture [10]")
    p.add_argument("--every", default="1", help="keep every N-th camera frame [1]")
    p.add_argument("--latency-ms", default="0", help="camera exposure-to-receipt latency, ms: the arm pose is taken "
                   "that much before each frame's receive time [0]")
    p.add_argument("--labels", action="store_true", help="store argmax label PNGs instead of probabilities")
    p.add_argument("--seed", default="0", help="mock scene seed [0]")
    p.add_argument("--out", metavar="DIR", help="the frame folder to write (needed without --views)")
    p.add_argument("--map-out", metavar="DIR", help="with --views: integrate the frames into a semantic map saved here")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.add_argument("--log", metavar="FILE.mcap", help="also log every frame (colour, depth, info, labels, the "
                                                     "labels in the class colours, /tf base -> camera) to a session log")
    p.set_defaults(func=_look_cmd)


def add_view_arguments(p: argparse.ArgumentParser, *, prefix: str = "") -> None:
    """The viewpoint flags of ``feelit look`` (and ``feelit probe --look``)."""
    g = p.add_argument_group("viewpoints (the arm moves; without them: freedrive)")
    m = g.add_mutually_exclusive_group()
    m.add_argument("--views", type=int, default=None, metavar="N",
                   help="generate N views over the table region and move the arm through them")
    m.add_argument("--views-file", metavar="FILE.toml", help="[[view]] entries: tcp_pose = [...] or eye_m + target_m")
    if not prefix:
        m.add_argument("--freedrive", action="store_true",
                       help="take --frames frames while the operator moves the arm (the default without views)")
    g.add_argument("--region", metavar="X0,Y0,X1,Y1", help="the table rectangle to view (base frame, m) [the mock "
                   "scene's table; on a real arm the workspace box's footprint]")
    g.add_argument("--table-z", type=float, default=None, metavar="Z", help="the table's height (base frame, m) [0]")
    g.add_argument("--view-distance", type=float, default=0.75, metavar="M",
                   help="camera distance from the point it looks at (m) [0.75]")
    g.add_argument("--view-tilt-deg", type=float, default=35.0, metavar="DEG", help="tilt from the vertical [35]")
    g.add_argument("--settle", type=float, default=0.3, metavar="S", help="wait at rest before the frame (s) [0.3]")
    if not prefix:
        g.add_argument("--ft", metavar="SPEC", help="the force-torque sensor the safety monitor watches while the arm "
                                                     "moves (a real arm; the mock cell brings its own)")
        add_config_arguments(g, "speeds, workspace box, safety limits")
        g.add_argument("--mock-speed", type=float, default=2.0, metavar="X",
                       help="with --robot mock: simulated seconds per real second [2]")
        g.add_argument("--dry-run", action="store_true", help="print the views (workspace-checked); move nothing")
        g.add_argument("--yes", action="store_true", help="do not ask for confirmation before moving")


def _look_cmd(args: argparse.Namespace) -> int:
    if args.views is not None or args.views_file:
        if args.freedrive:
            raise ValueError("--freedrive and --views/--views-file: choose one")
        return look_views_cmd(args)
    from .look import freedrive_cmd

    return freedrive_cmd(args)
