"""``feelit probe --look --auto K``: one session that maps, chooses where to touch, touches and reports.

::

    feelit probe --mock --look --views 6 --auto 3 --camera mock --calib camera.toml --segmenter segnet --yes
    feelit probe --robot 192.168.1.10 --ft can:socketcan:can0 --workspace ... --look --views 10 --auto 6 \\
                 --camera realsense --calib camera.toml --segmenter onnx:segformer.onnx

Why these flags of ``feelit probe`` rather than a command of its own: the session *is* a probing
session (the same checks before anything connects, the same plan, confirmation, stop signals,
session log, map saving and exit codes), and the two additions are independent: ``--look`` maps
the table first (the arm moves the camera through viewpoints: :mod:`feelit.look_session`),
``--auto K`` lets the planner choose the targets (:func:`probe.plan.plan_next`, what
``feelit plan`` ranks), re-planned on the updated map after each touch. ``--auto K`` alone plans
on a saved map (``--map``); ``--look`` alone probes ``--targets`` / ``--at`` on the new map.

Order: checks without hardware (config, views in the workspace box, calibration, segmenter),
the views and the plan's settings printed (``--dry-run`` stops here), confirmation, the cell
connected, the log opened; the look (every frame logged: colour, depth, info, labels, ``/tf``
base -> camera, and its exact pose as ``feelit.look.frame.<k>`` metadata), the map saved; then
``K`` times: plan on the map as it is, print the choice and the region it updates, probe it,
update the map, save it. The report: the expected number of wrong ``E[mu] < T`` decisions
before and after, the map's top-down PNGs and PLY, and on the mock (which knows the truth) the
demo's per-patch table and report PNG. The map integrates each frame's argmax labels, exactly
what ``/camera/labels`` logs, so ``feelit replay`` can rebuild it from the log.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["look_touch_cmd"]

log = logging.getLogger(__name__)

def look_touch_cmd(args: argparse.Namespace) -> int:
    """The handler of ``feelit probe --look`` / ``--auto K`` (see the module docstring)."""
    from estimator import MaterialTable
    from estimator.map import MapConfig, SemanticMap
    from estimator.map.select import describe_region
    from logs import SessionLog
    from perception.calib_file import read_calibration
    from perception.segment import parse_segmenter_spec
    from probe.answer import table_metadata
    from probe.filtering import FilteredWrenchLog
    from probe.routine import ProbeInterrupted
    from probe.session import RegionTracker, SessionOutcome, StatusLine, StatusPrinter, run_session
    from probe.signals import StopSignal, stop_signals
    from probe.targets import check_targets, load_targets, parse_at

    from probe.plan import describe_plan, plan_config, plan_next
    from probe.replay.map_rebuild import add_look_metadata, targets_json

    from .check_cmd import sensor_precision
    from .look import _segmenter, open_any_camera
    from .look_session import (LabelsOnly, confirm, demo_scene, format_views, mock_camera_on, run_look, save_map,
                               segmenter_identity, ur_pose, views_for, views_metadata)
    from .cell import (check_log_dir as _check_log_dir, config_from_args, format_relaxed, hardware,
                       log_above as _log_above, mock_world, open_map as _open_map, record_streams as _record_streams)
    from .guard import controller_ceiling
    from .regions import region_config

    # ---------------------------------------------------------------- checks without hardware
    if args.mock and args.ft:
        raise ValueError("--ft with --mock: the mock cell brings its own sensor (drop --ft, or drop --mock to "
                         "use the sensor)")
    if args.auto is not None and args.auto < 1:
        raise ValueError(f"--auto must be a positive number of touches, got {args.auto}")
    if args.auto is not None and (args.targets or args.at):
        raise ValueError("--auto K plans the targets: drop --targets / --at")
    if args.auto is None and not (args.targets or args.at):
        raise ValueError("--look: give the targets (--targets / --at) or let the planner choose them (--auto K)")
    if args.look and (args.map or args.frames):
        raise ValueError("--look builds the map: drop --map / --frames (or drop --look to use that map)")
    if not args.look and not (args.map or args.frames):
        raise ValueError("--auto K without --look plans on a map: give --map DIR or --frames DIR")
    cfg, relaxed = config_from_args(args, args.mock, args.mock_speed)
    table = MaterialTable.builtin(args.table)
    threshold = args.threshold if args.threshold is not None else (
        table.decision.threshold if table.decision else 0.25)
    rc = region_config(args)
    targets = []
    if args.auto is None:
        targets = load_targets(args.targets) if args.targets else [parse_at(s, i) for i, s in enumerate(args.at)]
        targets = check_targets(cfg, targets)
    log_path = Path(args.log) if args.log else Path("runs") / time.strftime("session-%Y%m%d-%H%M%S.mcap")
    if log_path.suffix != ".mcap":
        raise ValueError(f"--log {log_path}: the session log's name must end in .mcap")
    _check_log_dir(log_path)
    if not args.dry_run and not args.overwrite and log_path.exists():
        raise ValueError(f"log file {log_path} exists (pass --overwrite or another --log)")
    args.log_path = log_path
    map_out = Path(args.map_out) if args.map_out else (Path(args.map) if args.map else
                                                       log_path.parent / f"{log_path.stem}-map")
    report_dir = log_path.parent / f"{log_path.stem}-report"
    scene = record = None
    views: list[Any] = []
    T_tc = None
    if args.look:
        if not args.camera or not args.calib:
            raise ValueError("--look needs the camera and its mounting: --camera SPEC --calib camera.toml")
        if args.views is None and not args.views_file:
            raise ValueError("--look needs viewpoints: --views N or --views-file FILE.toml")
        if (args.camera.split(":")[0] == "mock") != bool(args.mock):
            raise ValueError("the mock camera rides only the mock cell: --camera mock with --mock")
        if args.segmenter != "none":
            parse_segmenter_spec(args.segmenter)
        T_tc = read_calibration(args.calib).T_tool_camera
        if args.mock:
            from mock_hw.scene import scene_record

            text = str(args.mock_scene).strip().lower()
            if text == "uniform":
                raise ValueError("--look on the mock needs a scene for the camera: --mock-scene SEED (or auto: seed 0)")
            try:
                seed = 0 if text == "auto" else int(text)
            except ValueError:
                raise ValueError(f"--mock-scene {args.mock_scene!r}: expected auto, uniform or an integer seed") \
                    from None
            scene = demo_scene(table, seed)
            record = scene_record(scene)
            args.mock_world = mock_world(str(seed), table, None)
        views, source, _ = views_for(args, cfg, T_tc, scene)
        smap = SemanticMap(table, MapConfig())
    else:
        smap = _open_map(args, table)
        args.mock_world = mock_world(args.mock_scene, table, args.map or args.frames) if args.mock else None
        from mock_hw.scene import read_scene_record

        record = read_scene_record(args.map or args.frames)
        if args.mock and args.mock_world.cell is not None:
            from mock_hw.scene import TableScene

            if args.mock_world.mismatch is None:
                scene = TableScene(table, seed=record["seed"], center_xy_m=tuple(record["center_xy_m"]),
                                   table_z_m=record["table_z_m"])
    args.ft_stale_s = cfg.safety.ft_stale_s
    if args.look:
        print(f"look: {len(views)} views ({source}), camera {args.camera}, mounting from {args.calib}, "
              f"segmenter {args.segmenter}")
        print(format_views(views))
    what = f"then up to {args.auto} touches chosen by the planner (re-planned after each)" if args.auto else \
        f"then {len(targets)} given targets"
    print(f"{what}; touch regions: the map's segment within {rc.radius_m:g} m; decision E[{table.symbol}] < "
          f"{threshold:g}; map saved to {map_out}")
    world = getattr(args, "mock_world", None)
    if world is not None:
        print(f"mock cell: {world.describe()}")
        if world.mismatch is not None:
            log.warning("map and mock cell disagree: %s", world.mismatch)  # one line, before anything moves
    if format_relaxed(relaxed):
        print(format_relaxed(relaxed))
    if args.dry_run:
        print("dry run: everything checked, nothing connected, nothing moved")
        return 0
    question = (f"move the arm through {len(views)} views and " if args.look else "") + \
        (f"probe up to {args.auto} planned targets?" if args.auto else f"probe {len(targets)} targets?")
    if not confirm(question, args.yes):
        print("cancelled: nothing moved")
        return 0
    meta: dict[str, Any] = {
        "session": {"command": "feelit probe --look" if args.look else "feelit probe --auto",
                    "argv": json.dumps(sys.argv), "mock": str(bool(args.mock)), "auto": str(args.auto or 0),
                    "threshold": repr(float(threshold))},
        "probe_config": {"json": cfg.to_json()},
        "mock_relaxation": {k: repr(v) for k, v in relaxed.items()} or {"none": ""},
        "material_table": table_metadata(table),
        "map_config": {"json": json.dumps(dataclasses.asdict(smap.config))},
        "region_config": {"json": json.dumps(dataclasses.asdict(rc))},
        "plan_config": {"class_weight": repr(plan_config(cfg).class_weight)},  # what plan_next uses
    }
    if world is not None:
        meta["mock_scene"] = world.metadata() if not args.look else {**world.metadata(), "cell": json.dumps(record)}
    if args.look:
        meta["look"] = views_metadata(views, source, args.settle, 0.0)
        meta["camera_calibration"] = {"file": str(args.calib),
                                      "T_tool_camera": json.dumps([float(v) for v in np.asarray(T_tc).reshape(-1)])}
    line = StatusLine(sys.stdout)
    tracker = RegionTracker(table, threshold=threshold, smap=smap, log_map=not args.no_map_log, region=rc)
    log_path.parent.mkdir(exist_ok=True)
    outcome = SessionOutcome()
    chosen: list[Any] = []
    err_before = None
    with stop_signals(), _log_above(line), contextlib.ExitStack() as stack:
        arm, ft, clock, rig = stack.enter_context(hardware(
            mock=args.mock, robot=args.robot, ft_spec=args.ft, mock_speed=args.mock_speed,
            world=getattr(args, "mock_world", None), ft_stale_s=cfg.safety.ft_stale_s,
            controller_force_ceiling_n=controller_ceiling(cfg), rt_priority=int(cfg.safety.rt_priority)))
        arm.check_ready()
        print(sensor_precision(ft, cfg))  # 0.5 s at rest: what this sensor's noise allows
        cam = seg = None
        if args.look:
            cam = mock_camera_on(arm, scene, _mock_size(args.camera), keep=len(views) + 8) if args.mock \
                else open_any_camera(args.camera)
            seg = _segmenter(args.segmenter, table, cam)
            meta["segmenter"] = segmenter_identity(args.segmenter, seg)
        raw_log = stack.enter_context(SessionLog(log_path, overwrite=args.overwrite, metadata=meta))
        raw_log.add_device_info(arm.info, "arm")
        raw_log.add_device_info(ft.info, "ft")
        raw_log.add_attachment("probe_config.json", cfg.to_json().encode(), "application/json")
        raw_log.add_attachment("material_table.toml", MaterialTable.builtin_text(args.table).encode(),
                               "application/toml")
        for f in (args.config, args.targets, args.calib, args.views_file, getattr(seg, "sidecar_path", None)):
            if f:
                raw_log.add_file(f)
        slog: Any = raw_log
        if args.live_filter_hz > 0:
            slog = FilteredWrenchLog.for_sensor(raw_log, ft.nominal_rate_hz, args.live_filter_hz)
        rlog = _record_streams(raw_log, slog, arm, ft, cfg, clock,
                               camera_in_tool=ur_pose(T_tc) if T_tc is not None else None)
        status = StatusPrinter(line=line)
        try:
            if args.look:
                stack.enter_context(cam)
                raw_log.add_device_info(cam.info.device, "camera")
                look = run_look(arm, ft, cam, cfg, views, T_tc, LabelsOnly(seg), smap, slog=rlog,
                                class_names=table.names, settle_s=args.settle, clock=clock, out=sys.stdout)
                add_look_metadata(raw_log, look.camera_frames, look.map_frames, smap)
                if look.map_frames:
                    save_map(smap, map_out, record)
                print(f"look: {len(look.map_frames)} of {len(views)} frames integrated, "
                      f"{len(smap.surface_voxels())} surface voxels; map saved to {map_out}")
                if look.abort is not None:
                    raw_log.add_metadata("feelit.session_end", {"reason": f"look: {look.abort.kind}: "
                                                                          f"{look.abort.detail}"})
                    print(f"look stopped: {look.abort.kind}: {look.abort.detail}", file=sys.stderr)
                    return 130 if look.signum is not None else 4
            err_before = _expected_errors(smap, threshold)
            todo = list(targets)
            k = 0
            while (args.auto is not None and k < args.auto) or (args.auto is None and todo):
                if args.auto is not None:
                    tgt, cand = plan_next(smap, cfg, threshold, rc, k)
                    if tgt is None:
                        print("planner: no valid candidate left")
                        break
                    print(describe_plan(tgt, cand))
                else:
                    tgt = todo.pop(0)
                    print(f"target {tgt.region_id}: updates {describe_region(tracker.preview(tgt.point_m), tgt.point_m)}")
                k += 1
                chosen.append(tgt)
                part = run_session(arm, ft, cfg, [tgt], tracker=tracker, log_=rlog, clock=clock, status=status,
                                   force=args.force, first_probe_id=len(outcome.results), retries=1)
                outcome.results += part.results
                outcome.answers += part.answers
                save_map(smap, map_out, record)
                if part.stopped_early:
                    outcome.stopped_early = part.stopped_early
                    break
        except ProbeInterrupted as e:
            what = "interrupted" if e.signum == signal.SIGINT else signal.Signals(e.signum).name
            print(f"{what}: stop sent and force mode left (the abort is in the log); log {log_path}", file=sys.stderr)
            save_map(smap, map_out, record)
            return e.exit_code
        except StopSignal as e:
            raw_log.add_metadata("feelit.session_end", {"reason": f"{e.name} between probes"})
            print(f"{e.name}: stopped between probes; log {log_path}", file=sys.stderr)
            save_map(smap, map_out, record)
            return e.exit_code
        err_after = _expected_errors(smap, threshold)
        raw_log.add_metadata("feelit.session_result", {
            "expected_wrong_before": repr(err_before), "expected_wrong_after": repr(err_after),
            "targets": targets_json(chosen)})
    _report(smap, scene, chosen, threshold, report_dir, err_before, err_after, outcome, log_path, map_out)
    if outcome.stopped_early or outcome.n_ok == 0:
        return 4
    return 0


def _mock_size(spec: str) -> tuple[int, int]:
    from .look_session import _mock_size as size

    return size(spec)


def _expected_errors(smap: Any, threshold: float) -> float:
    """The surface's expected number of wrong ``E[mu] < threshold`` decisions (voxels)."""
    from estimator.plan import decision_error

    q = smap.query_voxels(smap.surface_voxels(), threshold)
    return float(np.sum(decision_error(q.prob_below, q.mean, threshold)))


def _report(smap: Any, scene: Any, targets: list[Any], threshold: float, out_dir: Path, err_before: Any,
            err_after: float, outcome: Any, log_path: Path, map_out: Path) -> None:
    """Print and write the session's report: expected wrong decisions before/after, the map's top-down
    PNGs and PLY; with the mock's truth, the demo's per-patch table and report PNG."""
    from estimator.map.export import export_ply, export_topdown

    out_dir.mkdir(parents=True, exist_ok=True)
    png_class, png_mu = export_topdown(smap, out_dir)
    ply = export_ply(smap, out_dir / "map_friction.ply", color_by="property")
    if err_before is not None:
        n = max(len(smap.surface_voxels()), 1)
        print(f"expected wrong decisions E[mu] < {threshold:g} over {n} surface voxels: {err_before:.1f} "
              f"({100 * err_before / n:.1f}%) before the touches, {err_after:.1f} ({100 * err_after / n:.1f}%) after")
    pngs = [png_class, png_mu]
    if scene is not None:
        from mock_hw.scene import evaluate_map
        from mock_hw.segnet import SegNet, SegNetConfig

        from .demo import _format_table, _report_png, friction_metrics

        ev = evaluate_map(scene, smap, threshold)
        net = SegNet(scene, SegNetConfig(seed=scene.seed))
        touched = {p.name for p in (scene.patch_at(t.point_m[0], t.point_m[1]) for t in targets) if p is not None}
        print(_format_table(ev, touched, [net.seen_as_name(i) for i in range(len(scene.patches))]))
        fm = friction_metrics(scene, smap, threshold)
        print(f"against the mock's truth over {ev.n_voxels} surface voxels: class accuracy vision alone "
              f"{ev.vision_accuracy:.3f}, vision + touch {ev.posterior_accuracy:.3f}; decision right "
              f"{fm['vision_decision_acc']:.3f} / {fm['touch_decision_acc']:.3f}")
        pngs.append(_report_png(scene, smap, ev, out_dir / "report.png", targets))
    print(f"probes: {len(outcome.results)} run, {outcome.n_ok} measurements accepted"
          f"{'; stopped early: ' + outcome.stopped_early if outcome.stopped_early else ''}")
    print(f"log:    {log_path}  (feelit replay --check {log_path})")
    print(f"map:    {map_out}/, {ply}")
    print(f"report: {', '.join(str(p) for p in pngs)}")
