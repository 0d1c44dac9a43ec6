"""Replay recomputer: the semantic map rebuilt from the logged camera frames, its touches and plans.

A ``feelit probe --look`` session logs every integrated frame: its images (``/camera/color``
rgb8, ``/camera/depth`` 32FC1 m, ``/camera/labels`` mono8, the argmax labels the map integrated)
and, as ``feelit.look.frame.<k>`` metadata, its exact camera-to-base pose and intrinsics (16 and
9 float64 in ``repr``: ``/tf`` carries a quaternion, which does not round-trip a rotation matrix
bit for bit) with the header stamp that finds its images. After the look it logs the map's
summary (``feelit.look.map``: :func:`map_summary`: the surface voxels and their label counts,
SHA-256 of both). Replay integrates the same frames in the same order into a new
:class:`estimator.map.SemanticMap` with the logged ``map_config`` and compares:

* the map: the surface voxel set and every surface voxel's label counts (float64, through the
  digest; on a difference, how many voxels and by how much);
* each touch: the logged touches are applied again to the rebuilt map in order (the region
  selected at the probe's recomputed contact point with the logged ``region_config``, the
  recomputed measurement: :func:`probe.replay.probe_results.cached_friction`), and the
  touched-voxel cloud it gives (coordinates, label counts, beliefs) must equal the logged
  ``/map/touched_voxels`` byte for byte;
* each plan (``--auto`` sessions): before touch ``k``, :func:`probe.plan.plan_next` on the
  rebuilt map (the logged probe config, threshold and ``plan_config`` class weight) must choose
  the logged target point.

Sessions logged before 2026-12-18 have no ``plan_config`` and a ``region_config`` without
``class_from`` / ``edge_rows``: they ran with the posterior-argmax region rule, no edge rows and
a planner that valued the decision alone, and are recomputed so (``_LEGACY_REGION``,
``_LEGACY_CLASS_WEIGHT``).

The integration runs open3d's TSDF on the CPU; measured: the rebuild is bit-identical to the
live map (see docs/readme/look.md), so every comparison here is exact.
"""
from __future__ import annotations

import hashlib
import json
import logging
from typing import Any, Mapping

import numpy as np

from probe.record import MAP_CLOUD_TOPIC, MAP_TOUCH_TOPIC, decoded

from .base import Comparison, Recomputer
from .probe_results import cached_friction

__all__ = ["RECOMPUTER", "recompute_map_rebuild", "rebuild_map", "map_summary", "frame_metadata",
           "add_look_metadata", "targets_json", "LOOK_FRAME_PREFIX", "MAP_SUMMARY"]

log = logging.getLogger(__name__)

#: the region rule and the planner's class weight of sessions logged before 2026-12-18 (their
#: ``region_config`` lacks these keys, and they have no ``plan_config``)
_LEGACY_REGION = {"class_from": "argmax", "edge_rows": False}
_LEGACY_CLASS_WEIGHT = 0.0

#: metadata record per integrated frame (written by ``feelit probe --look``)
LOOK_FRAME_PREFIX = "feelit.look.frame."
#: metadata record of the map after the look
MAP_SUMMARY = "feelit.look.map"

_DTYPES = {"rgb8": (np.uint8, 3), "mono8": (np.uint8, 1), "32FC1": (np.float32, 1)}


def map_summary(smap: Any) -> dict[str, str]:
    """The map's surface voxels (int64 coordinates, sorted by key) and their raw label counts
    (float64): counts, totals and the SHA-256 of both arrays' bytes."""
    vox = np.ascontiguousarray(smap.surface_voxels(), dtype=np.int64)
    counts = np.ascontiguousarray(smap.counts_of_voxels(vox)[0], dtype=np.float64)
    h = hashlib.sha256(vox.tobytes())
    h.update(counts.tobytes())
    return {"n_frames": str(smap.n_frames), "n_surface": str(len(vox)), "counts_total": repr(float(counts.sum())),
            "sha256": h.hexdigest()}


def frame_metadata(k: int, camera_frame: Any, map_frame: Any) -> dict[str, str]:
    """The ``feelit.look.frame.<k>`` record of an integrated frame: the exact camera-to-base pose and
    intrinsics (float64 ``repr``, which round-trips bit for bit), the frame's sequence number and its
    header stamp (device time when the camera has one, else host receive time: the stamp
    :func:`feelit.look.log_frame` puts on its images)."""
    stamp = camera_frame.device_ns if camera_frame.device_ns else camera_frame.host_ns
    return {"index": str(k), "name": str(map_frame.name), "seq": str(camera_frame.seq), "stamp_ns": str(stamp),
            "host_ns": str(camera_frame.host_ns),
            "pose": json.dumps([float(v) for v in np.asarray(map_frame.pose, dtype=np.float64).reshape(-1)]),
            "intrinsics": json.dumps([float(v) for v in np.asarray(map_frame.intrinsics, np.float64).reshape(-1)])}


def add_look_metadata(slog: Any, camera_frames: Any, map_frames: Any, smap: Any = None) -> None:
    """Write what this recomputer rebuilds a map from: one :func:`frame_metadata` record per
    integrated frame and, with ``smap``, its :func:`map_summary` (``slog.add_metadata``)."""
    for k, (f, mf) in enumerate(zip(camera_frames, map_frames)):
        slog.add_metadata(f"{LOOK_FRAME_PREFIX}{k}", frame_metadata(k, f, mf))
    if smap is not None:
        slog.add_metadata(MAP_SUMMARY, map_summary(smap))


def targets_json(targets: Any) -> str:
    """The ``targets`` entry of a session's ``feelit.session_result``: the region id and point of
    each target, in the order probed (the plans this recomputer compares)."""
    return json.dumps([{"region_id": t.region_id, "point_m": list(t.point_m)} for t in targets])


def _image(msg: Any) -> np.ndarray:
    dtype, ch = _DTYPES.get(msg.encoding, (None, 0))
    if dtype is None:
        raise ValueError(f"camera image encoding {msg.encoding!r} (expected rgb8, mono8 or 32FC1)")
    row = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    a = row[:, : msg.width * ch * np.dtype(dtype).itemsize].copy().view(dtype)
    return a.reshape(msg.height, msg.width, ch) if ch > 1 else a.reshape(msg.height, msg.width)


def _frame_records(meta: Mapping[str, Mapping[str, str]]) -> list[Mapping[str, str]]:
    recs = [v for k, v in meta.items() if k.startswith(LOOK_FRAME_PREFIX)]
    return sorted(recs, key=lambda r: int(r["index"]))


def rebuild_map(reader: Any) -> tuple[Any, Any]:
    """``(SemanticMap, MaterialTable)`` rebuilt from the logged frames (see the module docstring).
    ValueError when the log lacks what the rebuild needs."""
    from estimator.map import Frame, MapConfig, SemanticMap
    from probe.answer import vision_from_metadata

    from .beliefs import table_from_metadata

    meta = reader.metadata()
    recs = _frame_records(meta)
    for key in ("material_table", "map_config"):
        if key not in meta:
            raise ValueError(f"the log has look frames but no {key} metadata")
    table = table_from_metadata(meta["material_table"])
    # the vision model the session fused the labels with (a calibrated one changes every belief)
    vision = vision_from_metadata(meta["vision_model"]) if "vision_model" in meta else None
    smap = SemanticMap(table, MapConfig(**json.loads(meta["map_config"]["json"])), vision=vision)
    images: dict[str, dict[int, Any]] = {}
    for topic in ("/camera/color", "/camera/depth", "/camera/labels"):
        images[topic] = {m.msg.stamp_ns: m.msg for m in decoded(reader, topic)}
    for r in recs:
        stamp = int(r["stamp_ns"])
        try:
            color, depth = images["/camera/color"][stamp], images["/camera/depth"][stamp]
        except KeyError:
            raise ValueError(f"look frame {r['index']}: no /camera/color or /camera/depth image stamped {stamp}") \
                from None
        lab = images["/camera/labels"].get(stamp)
        K = np.asarray(json.loads(r["intrinsics"]), dtype=np.float64).reshape(3, 3)
        T = np.asarray(json.loads(r["pose"]), dtype=np.float64).reshape(4, 4)
        smap.integrate(Frame(_image(color), _image(depth), K, T, None if lab is None else _image(lab),
                             name=r.get("name", "")))
    return smap, table


def _counts_diff(logged: Mapping[str, str], again: Mapping[str, str]) -> str:
    return (f"surface voxels {logged.get('n_surface')} logged, {again['n_surface']} rebuilt; label counts total "
            f"{logged.get('counts_total')} logged, {again['counts_total']} rebuilt")


def recompute_map_rebuild(reader: Any, overrides: Mapping[str, str]) -> list[Comparison]:
    """The map, its touches and its plans recomputed from the logged frames (see the module docstring)."""
    from estimator.map.select import RegionConfig
    from probe.config import ProbeConfig
    from probe.plan import plan_next
    from probe.session import RegionTracker

    meta = reader.metadata()
    recs = _frame_records(meta)
    if not recs:
        return []
    smap, table = rebuild_map(reader)
    out: list[Comparison] = []
    again = map_summary(smap)
    logged = meta.get(MAP_SUMMARY)
    if logged is None:
        out.append(Comparison(f"map from {len(recs)} frames", "logged", again["sha256"][:12], False,
                              f"no {MAP_SUMMARY} metadata to compare with"))
    else:
        same = logged.get("sha256") == again["sha256"]
        out.append(Comparison(f"map from {len(recs)} frames", f"{logged.get('n_surface')} voxels",
                              f"{again['n_surface']} voxels", same,
                              "surface voxels and label counts bit-equal (sha256)" if same
                              else "differs: " + _counts_diff(logged, again)))
    session = meta.get("session", {})
    threshold = float(session.get("threshold", "0.25"))
    rc = RegionConfig(**{**_LEGACY_REGION, **json.loads(meta["region_config"]["json"])}) \
        if "region_config" in meta else None
    class_weight = float(meta.get("plan_config", {}).get("class_weight", _LEGACY_CLASS_WEIGHT))
    tracker = RegionTracker(table, threshold=threshold, smap=smap, region=rc)
    result = meta.get("feelit.session_result", {})
    targets = json.loads(result.get("targets", "[]"))
    auto = int(session.get("auto", "0") or 0) > 0
    cfg = ProbeConfig.from_json(meta["probe_config"]["json"]) if "probe_config" in meta else None
    touches = [(rec.msg, t) for rec, t in zip(decoded(reader, MAP_CLOUD_TOPIC), decoded(reader, MAP_TOUCH_TOPIC))]
    done = 0
    for k, tgt in enumerate(targets):
        if auto and cfg is not None:
            new, _ = plan_next(smap, cfg, threshold, rc, k, class_weight)
            got = None if new is None else [float(v) for v in new.point_m]
            want = [float(v) for v in tgt["point_m"]]
            out.append(Comparison(f"plan {k}", str([round(v, 4) for v in want]),
                                  None if got is None else str([round(v, 4) for v in got]), got == want,
                                  "the planner's choice on the rebuilt map, before touch k" if got == want
                                  else f"differs: logged {want}, recomputed {got}"))
        while done < len(touches) and touches[done][1].msg.region_id == tgt["region_id"]:
            cloud, t = touches[done][0], touches[done][1].msg
            done += 1
            out.append(_touch(reader, tracker, cloud, t))
    return out


def _touch(reader: Any, tracker: Any, cloud: Any, t: Any) -> Comparison:
    name = f"rebuilt map touch {t.region_id} (probe {t.probe_id})"
    try:
        fr = cached_friction(reader, int(t.probe_id))
    except ValueError as e:
        return Comparison(name, "logged", None, False, f"cannot recompute the probe: {e}")
    if fr.measurement is None:
        return Comparison(name, "logged", None, False, "the probe no longer yields a measurement")
    tracker.touch(t.region_id, fr.contact_point_m, fr.measurement, int(t.probe_id))
    msgs = dict(tracker.map_messages(t.stamp_ns))
    mine = msgs.get(MAP_CLOUD_TOPIC)
    if mine is None:
        return Comparison(name, f"{cloud.width} voxels", None, False, "the rebuilt touch updated no voxel")
    a, b = cloud.to_structured(), mine.to_structured()
    same = a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    detail = (f"touched voxels, their label counts and beliefs byte-equal ({cloud.width} voxels)" if same else
              f"differs: {cloud.width} voxels logged, {mine.width} rebuilt")
    return Comparison(name, f"{cloud.width} voxels", f"{mine.width} voxels", same, detail)


RECOMPUTER = Recomputer("map_rebuild", recompute_map_rebuild)
