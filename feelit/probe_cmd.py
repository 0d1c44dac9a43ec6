"""``feelit probe``: the operator's probing session on a real arm (or ``--mock``).

::

    feelit probe --robot 192.168.1.10 --ft can:socketcan:can0 --targets targets.toml \\
                 [--config probe.toml] [--set drag.speed_mm_s=5] [--map DIR | --frames DIR] \\
                 [--log FILE.mcap] [--dry-run] [--yes] [--force]

Order of work: everything that can be checked without hardware is checked first
(config, targets, workspace: exit 2 with the reason); then the arm and the sensor
are connected and identified, the arm's modes are checked (exit 3 with the reason:
unreachable, not in remote control, protective stop, sensor not answering, wrong
sensor type); the plan is printed and confirmed (``--yes`` skips the question,
``--dry-run`` stops here, nothing moves); then every target is probed, with the
live status line, the friction result and the estimator's answer after each.
Everything goes to one MCAP session log. Ctrl-C stops the arm, leaves force mode,
closes the log and exits 130.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import time
from pathlib import Path
from typing import Any

from .cell import (check_log_dir as _check_log_dir, config_from_args, format_relaxed, hardware,
                   log_above as _log_above, mock_world, open_map as _open_map, record_streams as _record_streams)
from .check_cmd import sensor_precision
from .guard import controller_ceiling
from .regions import add_region_arguments, region_config

__all__ = ["register", "probe_cmd"]

log = logging.getLogger(__name__)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "probe", help="probe surfaces with the arm and report friction and material beliefs",
        description="Run force-controlled friction probes at the given targets on a UR arm with a force-torque "
                    "sensor, and update the material/friction belief of every touched region.")
    p.add_argument("--robot", metavar="IP", help="the UR controller's address (remote control must be on)")
    p.add_argument("--ft", metavar="SPEC", help="force-torque sensor: can:<interface>:<channel>[@bitrate], "
                                                "serial:<port>[@baud] or ur:<host> (the arm's own sensor)")
    p.add_argument("--mock", action="store_true",
                   help="start a mock cell (mock UR controller + mock RFT sensor) and probe it instead of hardware; "
                        "--robot then picks its loopback address [127.0.0.2]")
    p.add_argument("--mock-speed", type=float, default=1.0, metavar="X",
                   help="with --mock: simulated seconds per real second [1]; on a busy machine also relax "
                        "the F/T staleness limit, e.g. --set safety.ft_stale_s=0.1")
    p.add_argument("--mock-scene", default="auto", metavar="auto|uniform|SEED",
                   help="with --mock: the mock cell's contact world. auto: the table the map was made from (its "
                        "scene.json, written by `feelit demo` and `feelit look --mock`), else a uniform surface; "
                        "uniform: mu_s 0.50 / mu_k 0.40 everywhere; SEED: the demo's table with that seed [auto]. "
                        "A map and a mock cell that disagree are reported before anything moves")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--targets", metavar="FILE", help="TOML file of [[target]] point_m/normal entries")
    g.add_argument("--at", action="append", default=[], metavar="X,Y,Z[,NX,NY,NZ]",
                   help="a target point (base frame, m) with optional normal; repeatable")
    p.add_argument("--config", metavar="FILE", help="probe config TOML [the shipped defaults]")
    p.add_argument("--workspace", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="the box the TCP must stay in (base frame, m); required on a real arm unless the config "
                        "sets safety.workspace_min_m/_max_m")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value, e.g. --set load.target_force_n=8 (repeatable)")
    m = p.add_mutually_exclusive_group()
    m.add_argument("--map", metavar="DIR", help="a semantic map folder (from `feelit map build`) to update and save")
    m.add_argument("--frames", metavar="DIR", help="a frames folder: build a map from it first")
    p.add_argument("--map-out", metavar="DIR",
                   help="where the updated map is saved [--map DIR itself; with --frames: <log name>-map/ beside "
                        "the log, never inside the input folder]")
    p.add_argument("--no-map-log", action="store_true",
                   help="with a map: do not log the touched voxels' beliefs (/map/touched_voxels, /map/touch) "
                        "after each touch; they cost ~68 bytes a voxel before compression")
    add_region_arguments(p)
    p.add_argument("--table", default="friction", help="material table: friction, or a TOML file [friction]")
    p.add_argument("--threshold", type=float, default=None, help="decision threshold on E[mu] [the table's]")
    p.add_argument("--log", metavar="FILE.mcap", help="session log [runs/probe-<time>.mcap]")
    p.add_argument("--live-filter-hz", type=float, default=30.0, metavar="HZ",
                   help="also log the wrench through a causal low-pass (2nd-order Butterworth) on "
                        "/ft/wrench_filtered, for live plots; 0 = off [30]")
    p.add_argument("--overwrite", action="store_true", help="replace an existing log file")
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None, metavar="HOST:PORT",
                   help="stream the session to Foxglove while it runs (a Foxglove WebSocket server; default "
                        "127.0.0.1:8765, loopback only unless --live-remote)")
    p.add_argument("--live-remote", action="store_true",
                   help="allow --live on a non-loopback address (the session is then visible on the network)")
    p.add_argument("--dry-run", action="store_true", help="connect, check and print the plan; move nothing")
    p.add_argument("--yes", action="store_true", help="do not ask for confirmation before moving")
    p.add_argument("--force", action="store_true",
                   help="hand measurements with failing quality flags to the estimator anyway")
    s = p.add_argument_group("one session: look, plan, touch (feelit.look_touch)")
    s.add_argument("--look", action="store_true",
                   help="map the table first: move the arm through viewpoints (--views N or --views-file) with "
                        "--camera, --calib and --segmenter, integrate the frames, save the map (--map-out)")
    s.add_argument("--auto", type=int, default=None, metavar="K",
                   help="let the planner choose K touches (the best by value of a touch, re-planned on the updated "
                        "map after each) instead of --targets / --at")
    s.add_argument("--camera", metavar="SPEC", help="with --look: realsense[:SERIAL], rsbag:FILE, folder:DIR or "
                                                     "mock[:size=WxH] (with --mock)")
    s.add_argument("--calib", metavar="camera.toml", help="with --look: from 'feelit calibrate-hand-eye'")
    s.add_argument("--segmenter", default="none", metavar="SPEC",
                   help="with --look: onnx:MODEL.onnx[,SIDECAR.toml], segnet or truth (mock camera only), or none")
    from .look_session import add_view_arguments

    add_view_arguments(p, prefix="probe")
    p.set_defaults(func=probe_cmd)


def _hardware(args: argparse.Namespace) -> Any:
    return hardware(mock=args.mock, robot=args.robot, ft_spec=args.ft, mock_speed=args.mock_speed,
                    world=getattr(args, "mock_world", None), ft_stale_s=args.ft_stale_s,
                    controller_force_ceiling_n=args.controller_force_ceiling_n, rt_priority=args.rt_priority)


def probe_cmd(args: argparse.Namespace) -> int:
    from estimator import MaterialTable
    from logs import SessionLog

    from probe.answer import table_metadata, vision_metadata
    from probe.filtering import FilteredWrenchLog
    from probe.routine import ProbeInterrupted
    from probe.signals import StopSignal, stop_signals
    from probe.session import RegionTracker, StatusLine, StatusPrinter, format_plan, run_session
    from probe.targets import check_targets, load_targets, parse_at

    if args.look or args.auto is not None:
        from .look_touch import look_touch_cmd

        return look_touch_cmd(args)
    if args.views is not None or args.views_file:
        raise ValueError("--views / --views-file are the viewpoints of --look")
    # ---------------------------------------------------------------- checks without hardware
    if args.mock and args.ft:
        raise ValueError("--ft with --mock: the mock cell brings its own sensor (drop --ft, or drop --mock to "
                         "use the sensor)")
    if args.mock_scene != "auto" and not args.mock:
        raise ValueError(f"--mock-scene {args.mock_scene}: only with --mock (it lays out the mock cell's table)")
    cfg, relaxed = config_from_args(args, args.mock, args.mock_speed)
    if args.targets:
        targets = load_targets(args.targets)
    else:
        targets = [parse_at(s, i) for i, s in enumerate(args.at)]
    try:
        targets = check_targets(cfg, targets)
    except ValueError as e:  # name the file the refused value came from
        raise ValueError(f"{e} (config {args.config})" if args.config else str(e)) from None
    if not (args.live_filter_hz >= 0):  # also NaN
        raise ValueError(f"--live-filter-hz must be >= 0 (0 = off), got {args.live_filter_hz}")
    rc = region_config(args)
    table = MaterialTable.builtin(args.table)
    if table.n is not None or table.comp_mean is not None:
        # the session's answers, the map and their replay use the Gaussian table with the seed's prior;
        # a fitted table's counts and mixture components are not logged for replay yet
        raise ValueError(f"--table {args.table}: a fitted table (feelit table fit: measurement counts or mixture "
                         "components) is for `feelit estimate` in this version; probe with a Gaussian table")
    smap = None
    if args.map or args.frames:
        smap = _open_map(args, table)
    args.mock_world = mock_world(args.mock_scene, table, args.map or args.frames) if args.mock else None
    log_path = Path(args.log) if args.log else Path("runs") / time.strftime("probe-%Y%m%d-%H%M%S.mcap")
    if log_path.suffix != ".mcap":
        raise ValueError(f"--log {log_path}: the session log's name must end in .mcap")
    _check_log_dir(log_path)
    live = None
    if args.live is not None:
        from .live import parse_live_address

        live = parse_live_address(args.live, allow_remote=args.live_remote)
    args.log_path = log_path
    if args.frames and args.map_out and Path(args.map_out).resolve().is_relative_to(Path(args.frames).resolve()):
        raise ValueError(f"--map-out {args.map_out}: inside the input folder --frames {args.frames}")
    if not args.dry_run and not args.overwrite:
        for p in (log_path, log_path.with_name(log_path.name + ".part")):
            if p.exists():
                raise ValueError(f"log file {p} exists (pass --overwrite, another --log, or `feelit recover` a .part)")
    args.ft_stale_s = cfg.safety.ft_stale_s
    args.controller_force_ceiling_n = controller_ceiling(cfg)
    args.rt_priority = int(cfg.safety.rt_priority)

    # log records go above the live status line (or the confirmation prompt), never glued onto it
    line = StatusLine(sys.stdout)
    # SIGTERM and SIGHUP end the session the way Ctrl-C does: motion stopped, abort recorded, log closed
    tracker = RegionTracker(table, threshold=args.threshold, smap=smap, log_map=not args.no_map_log, region=rc)
    # the region each touch will update, from the map as it is now (the touch selects it again at the
    # measured contact point, after the touches before it)
    regions = None
    if smap is not None:
        from estimator.map.select import describe_region

        regions = [describe_region(tracker.preview(t.point_m), t.point_m) for t in targets]
    with stop_signals(), _log_above(line), _hardware(args) as (arm, ft, clock, rig):
        arm.check_ready()
        print(format_plan(cfg, targets, arm.info, ft.info, regions))
        print(sensor_precision(ft, cfg))  # 0.5 s at rest: what this sensor's noise allows
        world = args.mock_world
        if world is not None:
            print(f"mock cell: {world.describe()}")
            if world.mismatch is not None:
                # one line, before anything moves (and in the log's metadata below)
                log.warning("map and mock cell disagree: %s", world.mismatch)
        if format_relaxed(relaxed):
            print(format_relaxed(relaxed))
        if args.dry_run:
            print("dry run: everything checked, nothing moved")
            return 0
        if not args.yes:
            if not sys.stdin.isatty():
                raise ValueError("no terminal to confirm on: pass --yes to probe without asking")
            try:
                line.show("move the arm? [y/N] ")
                answer = input().strip().lower()
            except EOFError:
                answer = ""
            finally:
                line.sticky = ""  # the operator's Enter ended the prompt's line
            if answer not in ("y", "yes"):
                print("cancelled: nothing moved")
                return 0
        meta = {
            "session": {"command": "feelit probe", "argv": json.dumps(sys.argv), "mock": bool(args.mock),
                        "targets": json.dumps([{"point_m": list(t.point_m), "normal": list(t.normal),
                                                "region_id": t.region_id} for t in targets])},
            "probe_config": {"json": cfg.to_json()},
            "mock_relaxation": {k: repr(v) for k, v in relaxed.items()} or {"none": ""},
            "material_table": table_metadata(table),
        }
        if world is not None:
            meta["mock_scene"] = world.metadata()
        vm = vision_metadata(getattr(smap, "vision", None))
        if vm is not None:
            meta["vision_model"] = vm
        log_path.parent.mkdir(exist_ok=True)  # the last level only (checked above)
        with contextlib.ExitStack() as live_stack, \
                SessionLog(log_path, overwrite=args.overwrite, metadata=meta) as raw_log:
            if live is not None:
                from .live import LiveConfig, LiveView

                from .live import SESSION_TOPICS

                view = live_stack.enter_context(LiveView(LiveConfig(*live)))
                view.advertise(SESSION_TOPICS)
                raw_log.add_tap(view.tap)
                print(f"live view: {view.url} (Foxglove: open connection, Foxglove WebSocket; layout "
                      f"docs/foxglove/feelit.json)", flush=True)
            raw_log.add_device_info(arm.info, "arm")
            raw_log.add_device_info(ft.info, "ft")
            # the exact inputs, as files a reader can open: the effective config, the table, and the
            # operator's own files
            raw_log.add_attachment("probe_config.json", cfg.to_json().encode(), "application/json")
            raw_log.add_attachment("material_table.toml", MaterialTable.builtin_text(args.table).encode(),
                                   "application/toml")
            for f in (args.config, args.targets):
                if f:
                    raw_log.add_file(f)
            slog: Any = raw_log
            if args.live_filter_hz > 0:
                slog = FilteredWrenchLog.for_sensor(raw_log, ft.nominal_rate_hz, args.live_filter_hz)
            status = StatusPrinter(line=line)
            try:
                slog = _record_streams(raw_log, slog, arm, ft, cfg, clock)
                outcome = run_session(arm, ft, cfg, targets, tracker=tracker, log_=slog, clock=clock,
                                      status=status, force=args.force,
                                      on_answer=(lambda _a: _save_map(smap, args)) if smap is not None else None)
            except ProbeInterrupted as e:
                what = "interrupted" if e.signum == signal.SIGINT else signal.Signals(e.signum).name
                print(f"{what}: stop sent and force mode left (the abort is in the log); log {log_path}",
                      file=sys.stderr)
                return e.exit_code
            except StopSignal as e:  # between two probes: nothing moves; the log closes normally
                raw_log.add_metadata("feelit.session_end", {"reason": f"{e.name} between probes"})
                print(f"{e.name}: stopped between probes; log {log_path}", file=sys.stderr)
                return e.exit_code
        print(f"{outcome.n_ok} of {len(targets)} probes gave a measurement; log: {log_path}")
        if smap is not None:
            print(f"map saved to {_map_out(args)}")
        if outcome.stopped_early or outcome.n_ok == 0:
            return 4
    return 0


def _map_out(args: argparse.Namespace) -> Path:
    if args.map_out:
        return Path(args.map_out)
    if args.map:
        return Path(args.map)
    return args.log_path.parent / f"{args.log_path.stem}-map"


def _save_map(smap: Any, args: argparse.Namespace) -> None:
    smap.save(_map_out(args))
