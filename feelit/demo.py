"""``feelit demo``: the whole look-then-touch loop on mock hardware.

1. A synthetic table-top (:class:`mock_hw.scene.TableScene`, one patch per class
   of the seed's friction table, true friction drawn per patch) is rendered from
   about ten camera poses; the segmentation-network stand-in
   (:class:`mock_hw.segnet.SegNet`) mislabels some patches in every view
   (wood as plastic, ice as snow, concrete as rock).
2. The semantic TSDF map (:class:`estimator.map.SemanticMap`) integrates the views.
3. The session picks touch targets with the planner (:func:`estimator.map.plan.plan_touches`,
   what ``feelit plan`` runs): the touch that most reduces the expected number of wrong
   ``E[mu] < threshold`` decisions over the surface, re-planned after each touch; the region a
   touch updates is the map's own segment (class, colour, normals, connectedness:
   :meth:`SemanticMap.select_segment`). Ground truth is used only to score. Then any ``--at`` points.
4. A mock work cell (:class:`mock_hw.rig.MockRig`: the contact world, the mock UR
   controller speaking RTDE/dashboard/script protocols, the mock Robotous RFT
   on python-can's virtual CAN bus) is driven by the *real* drivers (ur_rtde's own
   clients, the RFT driver over python-can) and the real probe routine; each accepted friction
   measurement updates the map's touched region.
5. The report: per patch the true class, vision's class, the posterior class,
   ``E[mu] +- sd`` and the true ``mu``; accuracy over the surface voxels for vision
   alone and vision + touch; the MCAP session log (replayable with
   ``feelit replay --check``), the map export and the report PNGs.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence, TextIO

import numpy as np

from .cell import mock_relaxation

__all__ = ["DemoOptions", "run_demo", "add_arguments", "register"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoOptions:
    seed: int = 0
    views: int = 10
    width: int = 320
    height: int = 240
    #: how many patches the session touches (chosen by value of a touch), besides --at
    targets: int = 6
    at: tuple[tuple[float, float, float], ...] = ()
    #: simulated seconds per real second for the mock cell
    speed: float = 2.0
    out_dir: Path = Path("runs/demo")
    overwrite: bool = True
    threshold: float = 0.25
    #: "calibrated" (the VisionModel fitted on held-out renders) or "dirichlet" (the seed's)
    vision: str = "calibrated"
    host: str = "127.0.0.2"
    #: stream the session to Foxglove while it runs: (host, port), or None
    live: tuple[str, int] | None = None
    probe_overrides: tuple[tuple[str, Any], ...] = ()


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``feelit demo``."""
    p = subparsers.add_parser(
        "demo", help="the whole look-then-touch loop on mock hardware (the README's main command)",
        description="Render a synthetic table-top, map it with a mislabelling network stand-in, probe the most "
                    "informative patches with the mock UR + mock RFT through the real drivers, and report "
                    "vision-only vs vision+touch accuracy.")
    add_arguments(p)
    p.set_defaults(func=_demo_cmd)
    return p


def _demo_cmd(args: argparse.Namespace) -> int:
    run_demo(options_from_args(args))
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="scene, network errors and noise seed [0]")
    p.add_argument("--views", type=int, default=10, help="camera views to integrate [10]")
    p.add_argument("--targets", type=int, default=6, help="patches to touch, chosen by value of a touch [6]")
    p.add_argument("--at", action="append", default=[], metavar="X,Y,Z",
                   help="also touch here (base frame, m; repeatable)")
    p.add_argument("--speed", type=float, default=2.0, help="mock cell speed-up over real time [2]")
    p.add_argument("--out", default="runs/demo", help="output folder (log, map, report) [runs/demo]")
    p.add_argument("--vision", choices=("calibrated", "dirichlet"), default="calibrated",
                   help="vision evidence model: the calibrated, correlation-discounted VisionModel, or the "
                        "seed's Dirichlet counts [calibrated]")
    p.add_argument("--host", default="127.0.0.2", help="loopback address of the mock UR controller [127.0.0.2]")
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None, metavar="HOST:PORT",
                   help="stream the session to Foxglove while it runs [127.0.0.1:8765]")
    p.add_argument("--size", default="320x240", help="rendered image size WxH [320x240]")


def _live(text: str | None) -> tuple[str, int] | None:
    if text is None:
        return None
    from .live import parse_live_address

    return parse_live_address(text)


def options_from_args(args: argparse.Namespace) -> DemoOptions:
    try:
        w, h = (int(v) for v in str(args.size).lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {args.size!r}: expected WxH, e.g. 320x240") from None
    if not (32 <= w <= 1920 and 24 <= h <= 1440):
        raise ValueError(f"--size {args.size!r}: width 32..1920 and height 24..1440")
    if args.views < 1:
        raise ValueError(f"--views must be >= 1, got {args.views}")
    if args.targets < 0:
        raise ValueError(f"--targets must be >= 0, got {args.targets}")
    if not 0.1 <= args.speed <= 8:
        raise ValueError(f"--speed must be in [0.1, 8], got {args.speed}")
    from probe.targets import parse_at

    at = tuple(parse_at(s, i).point_m for i, s in enumerate(args.at))
    return DemoOptions(seed=args.seed, views=args.views, width=w, height=h, targets=args.targets, at=at,
                       speed=args.speed, out_dir=Path(args.out), vision=args.vision, host=args.host,
                       live=_live(args.live))


# --------------------------------------------------------------------------- pieces



def _fit_vision_model(table: Any, scene_cls: Any, segnet_cls: Any, seg_cfg: Any, opts: DemoOptions) -> Any:
    """Calibrate the network's confusion matrix and its per-frame noise on held-out renders
    (another scene seed), as a user would on a validation set, then use them in the map.

    The frame noise ``eps`` of the correlated hypothesis: each patch or box of the held-out
    scene is one surface seen in 6 views; its most frequent label is its shared label and
    ``eps = k/(k-1) x`` the fraction of its pixels showing another
    (:func:`estimator.vision.frame_noise_from_labels`; 0.047-0.059 for seeds 0-2)."""
    from estimator.vision import VisionModel, confusion_counts, frame_noise_counts, frame_noise_from_labels

    val_scene = scene_cls(table, seed=opts.seed + 1000)
    net = segnet_cls(val_scene, seg_cfg)
    from mock_hw.scene import Camera

    cam = Camera.default(160, 120)
    counts = np.zeros((table.k, table.k))
    n_items = len(val_scene.patches) + len(val_scene.boxes)  # render.patch_id indexes patches, then boxes
    surfaces = np.zeros((n_items, table.k))
    for j, pose in enumerate(val_scene.views(6, seed=opts.seed + 1000)):
        r = val_scene.render(pose, cam, view_index=j)
        pred = net.predict(r)
        counts += confusion_counts(pred, r.labels, table.k)
        surfaces += frame_noise_counts(pred, r.patch_id, n_items, table.k)
    conf = counts + 1.0  # a minimum-count prior, as `feelit calibrate` uses: no pair is impossible
    conf /= conf.sum(axis=1, keepdims=True)
    return VisionModel(tuple(table.names), conf, name="demo-calibrated", frame_noise=frame_noise_from_labels(surfaces))


def choose_targets(report: Any, n: int, threshold: float) -> list[int]:
    """The ground-truth heuristic the demo used before the planner (kept as the benchmark's reference,
    ``bench/bench_plan.py``): patch indices by ``min(P(mu < threshold), 1 - P) + 0.5 * class
    uncertainty`` at the patch centre (vision only; it knows where the patches are)."""
    scores = []
    for p in report.patches:
        if p.n_voxels == 0:
            continue
        decision_unc = min(p.center_prob_below, 1.0 - p.center_prob_below)
        scores.append((decision_unc + 0.5 * p.uncertainty, p.index))
    scores.sort(reverse=True)
    return [i for _, i in scores[:n]]


def run_demo(opts: DemoOptions, out: TextIO | None = None) -> dict[str, Any]:
    """Run the demo; print the report to ``out``; return a summary (paths, accuracies, per patch)."""
    from drivers import open_ft
    from drivers.ur import URArm
    from estimator import MaterialTable
    from estimator.map import MapConfig, SemanticMap
    from estimator.map.export import export_ply, export_topdown
    from logs import SessionLog
    from estimator.map.select import RegionConfig
    from probe.answer import table_metadata, vision_metadata
    from probe.config import ProbeConfig, Target
    from probe.filtering import FilteredWrenchLog
    from probe.plan import describe_plan, plan_config, plan_next
    from probe.replay.map_rebuild import add_look_metadata, targets_json
    from probe.session import RegionTracker, SessionOutcome, StatusPrinter, run_session

    from mock_hw.rig import MockRig, RigConfig
    from mock_hw.scene import TableScene, evaluate_map, scene_record, write_scene_record
    from mock_hw.segnet import SegNet, SegNetConfig

    from .session_log import StreamRecorder, routine_log, static_transforms

    out = out or sys.stdout
    t_start = time.monotonic()
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    table = MaterialTable.builtin("friction")
    scene = TableScene(table, seed=opts.seed)
    seg_cfg = SegNetConfig(seed=opts.seed)
    net = SegNet(scene, seg_cfg)
    vision = _fit_vision_model(table, TableScene, SegNet, seg_cfg, opts) if opts.vision == "calibrated" else None
    smap = SemanticMap(table, MapConfig(), vision=vision)
    mislabeled = [p.name for i, p in enumerate(scene.patches) if net.seen_as_name(i) != p.class_name]

    log_path = opts.out_dir / "session.mcap"
    # the mock cell runs `speed` times faster than real time, so a 20 ms staleness limit is 20/speed ms
    # of real scheduling jitter: mock_relaxation keeps 100 / 200 / 200 ms of real time (safety.mock_cell)
    # (printed below and logged); every other limit is a real arm's default
    relaxed = mock_relaxation(opts.speed)
    cfg = ProbeConfig().with_overrides({**relaxed, **dict(opts.probe_overrides)})
    rig_cfg = RigConfig(host=opts.host, patches=tuple(scene.world_patches()), seed=opts.seed, speed=opts.speed,
                        ft_rate_hz=500)
    region_cfg = RegionConfig()
    meta = {
        # "auto" and "threshold", with the map, region and plan configs and the frames' records below:
        # what `feelit replay` needs to rebuild the map from the logged frames and to plan again
        "session": {"command": "feelit demo", "argv": json.dumps(sys.argv), "seed": opts.seed,
                    "views": opts.views, "speed": opts.speed, "vision": opts.vision,
                    "auto": str(opts.targets if not opts.at else 0), "threshold": repr(float(opts.threshold))},
        "probe_config": {"json": cfg.to_json()},
        "map_config": {"json": json.dumps(dataclasses.asdict(smap.config))},
        "region_config": {"json": json.dumps(dataclasses.asdict(region_cfg))},
        "plan_config": {"class_weight": repr(plan_config(cfg).class_weight)},  # what plan_next uses
        "mock_relaxation": {k: repr(v) for k, v in relaxed.items()} or {"none": ""},
        "material_table": table_metadata(table),
        "scene_truth": {"patches": json.dumps([{"name": p.name, "class": p.class_name, "mu": p.mu,
                                                "rect_m": [p.x_min_m, p.x_max_m, p.y_min_m, p.y_max_m]}
                                               for p in scene.patches])},
    }
    if vision is not None:
        meta["vision_model"] = vision_metadata(vision)
    print(f"feelit demo: seed {opts.seed}, {len(scene.patches)} patches, {opts.views} views, "
          f"vision model: {opts.vision}; the network mislabels {', '.join(mislabeled) or 'nothing'}", file=out)
    if relaxed:
        print(f"mock cell ({opts.speed:g}x real time, controller on this host): staleness limits relaxed to "
              + ", ".join(f"{k} = {v * 1e3:g} ms" for k, v in relaxed.items() if k != "safety.mock_cell")
              + " (simulated time; a real arm keeps 20 / 100 / 100 ms)", file=out)

    from probe.realtime import session_gc

    with contextlib.ExitStack() as live_stack, session_gc(), MockRig(rig_cfg) as rig, \
            SessionLog(log_path, overwrite=opts.overwrite, metadata=meta) as slog:
        if opts.live is not None:
            from .live import SESSION_TOPICS, LiveConfig, LiveView

            view = live_stack.enter_context(LiveView(LiveConfig(*opts.live)))
            view.advertise({**SESSION_TOPICS, "/camera/color": "sensor_msgs/msg/Image"})
            slog.add_tap(view.tap)
            print(f"live view: {view.url} (Foxglove: open connection, Foxglove WebSocket; layout "
                  f"docs/foxglove/feelit.json)", file=out, flush=True)
        clock = rig.clock
        from .calibrate_cmd import MOCK_T_TOOL_CAMERA
        from .guard import controller_ceiling
        from .look import SegNetSegmenter
        from .look_session import LabelsOnly, check_views, generate_views, mock_camera_on, pose_matrix, run_look

        tracker = RegionTracker(table, threshold=opts.threshold, smap=smap, region=region_cfg)
        at_targets = [Target(xyz, region_id=f"at{j}") for j, xyz in enumerate(opts.at)]
        for t in at_targets:
            cfg.validate(t)
        targets: list[Any] = []
        truth_of: dict[str, str] = {}  # region id -> the patch under it (ground truth: scoring only)
        # the camera rides the tool at the mock's mounting (what a hand-eye calibration gives a real cell); the
        # views are generated over the scene's table and checked against the workspace box, as `feelit look`'s
        T_tc = pose_matrix(MOCK_T_TOOL_CAMERA)
        x0, x1, y0, y1 = scene.extent_m
        views = generate_views((x0, y0, x1, y1), scene.table_z_m, T_tc, opts.views)
        check_views(views, cfg, scene.table_z_m)

        with URArm(rig.robot_host, clock=clock, watchdog_hz=rig.watchdog_hz,
                   controller_force_ceiling_n=controller_ceiling(cfg)) as arm, \
                open_ft(rig.ft_spec, clock=clock, stale_after_s=cfg.safety.ft_stale_s) as ft:
            slog.add_device_info(arm.info, "arm")
            slog.add_device_info(ft.info, "ft")
            slog.add_attachment("probe_config.json", cfg.to_json().encode(), "application/json")
            slog.add_attachment("material_table.toml", MaterialTable.builtin_text("friction").encode(),
                                "application/toml")
            live = FilteredWrenchLog.for_sensor(slog, ft.nominal_rate_hz)  # /ft/wrench_filtered, for live plots
            # the arm and F/T streams for the whole session, the look too; the transform tree: the scene's map
            # frame is the arm's base frame (the mock cell's patches are placed in base coordinates), the
            # camera is on the tool (tool0 -> camera)
            static = static_transforms(clock.monotonic_ns(), sensor_rotvec_rad=cfg.tool.sensor_rotvec_rad,
                                       sensor_frame=cfg.tool.sensor_frame, camera_in_tool=MOCK_T_TOOL_CAMERA)
            with StreamRecorder(live, arm, ft, static=static):
                # ---------------------------------------------------------------- look: the arm moves the
                # mock camera through the views (ur_rtde, the safety monitor guarding every move); the
                # stand-in network labels each frame from the camera's own render; each frame is integrated
                # at T_base_tool(t_frame) x T_tool_camera
                t0 = time.monotonic()
                cam = mock_camera_on(arm, scene, (opts.width, opts.height), keep=opts.views + 8)
                with cam:
                    slog.add_device_info(cam.info.device, "camera")
                    look = run_look(arm, ft, cam, cfg, views, T_tc, LabelsOnly(SegNetSegmenter(cam, seg_cfg)), smap,
                                    slog=routine_log(live), class_names=table.names, clock=clock)
                add_look_metadata(slog, look.camera_frames, look.map_frames, smap)  # what `feelit replay` rebuilds
                if look.abort is not None:
                    raise RuntimeError(f"demo: the look stopped: {look.abort.kind}: {look.abort.detail}")
                t_map = time.monotonic() - t0
                before = evaluate_map(scene, smap, opts.threshold)
                print(f"mapped {len(look.map_frames)} views (the arm moving the camera) in {t_map:.1f} s: "
                      f"{before.n_voxels} surface voxels, vision-only accuracy {before.vision_accuracy:.3f}", file=out)
                print(f"probing up to {opts.targets} planned targets (re-planned after each touch) and "
                      f"{len(at_targets)} --at points with the mock UR ({rig.robot_host}, via ur_rtde) and the "
                      f"mock RFT ({rig.ft_spec}), {opts.speed:g}x real time", file=out)
                outcome = SessionOutcome()
                status = StatusPrinter(out, tty=False, interval_s=5.0)
                n_planned = 0
                while True:
                    if n_planned < opts.targets:
                        tgt, cand = plan_next(smap, cfg, opts.threshold, region_cfg, n_planned)
                        if tgt is None:
                            print("planner: no valid candidate left", file=out)
                            n_planned = opts.targets
                            continue
                        n_planned += 1
                        print(describe_plan(tgt, cand), file=out)
                    elif at_targets:
                        tgt = at_targets.pop(0)
                    else:
                        break
                    patch = scene.patch_at(tgt.point_m[0], tgt.point_m[1])
                    truth_of[tgt.region_id] = patch.name if patch is not None else tgt.region_id
                    targets.append(tgt)
                    part = run_session(arm, ft, cfg, [tgt], tracker=tracker, log_=routine_log(live), clock=clock, out=out,
                                       status=status, retries=1, first_probe_id=len(outcome.results))
                    outcome.results += part.results
                    outcome.answers += part.answers
                    if part.stopped_early:
                        outcome.stopped_early = part.stopped_early
                        break
            health = ft.health()
        after = evaluate_map(scene, smap, opts.threshold)
        slog.add_metadata("feelit.session_result", {"targets": targets_json(targets)})
        slog.add_metadata("demo_result", {"vision_accuracy": after.vision_accuracy,
                                          "posterior_accuracy": after.posterior_accuracy,
                                          "ft_health": json.dumps(dataclasses.asdict(health))})
    # -------------------------------------------------------------------- report
    map_dir = opts.out_dir / "map"
    smap.save(map_dir)
    # which table made this map: `feelit probe --mock --map` lays out the same contact world from it
    write_scene_record(map_dir, scene_record(scene))
    ply = export_ply(smap, opts.out_dir / "map_friction.ply", color_by="property")
    png_class, png_mu = export_topdown(smap, opts.out_dir)
    report_png = _report_png(scene, smap, after, opts.out_dir / "report.png", targets)
    touched = {truth_of[t.region_id] for t in targets}
    print(_format_table(after, touched, [net.seen_as_name(i) for i in range(len(scene.patches))]), file=out)
    print(f"accuracy over {after.n_voxels} surface voxels: vision alone {after.vision_accuracy:.3f}, "
          f"vision + touch {after.posterior_accuracy:.3f}", file=out)
    fm = friction_metrics(scene, smap, opts.threshold)
    print(f"friction over the same voxels: mean |E[mu] - true mu| vision alone {fm['vision_mu_abs_err']:.3f}, "
          f"vision + touch {fm['touch_mu_abs_err']:.3f}; decision E[mu] < {opts.threshold:g} right for "
          f"{fm['vision_decision_acc']:.3f} / {fm['touch_decision_acc']:.3f} of them", file=out)
    print(f"probes: {len(outcome.results)} run, {outcome.n_ok} measurements accepted"
          f"{'; stopped early: ' + outcome.stopped_early if outcome.stopped_early else ''}", file=out)
    print(f"log:    {log_path}  (feelit info / feelit replay --check {log_path})", file=out)
    print(f"map:    {map_dir}/, {ply}", file=out)
    print(f"report: {report_png}, {png_class}, {png_mu}", file=out)
    print(f"done in {time.monotonic() - t_start:.1f} s", file=out)
    summary = {
        "log": str(log_path), "map_dir": str(map_dir), "report_png": str(report_png),
        "vision_accuracy": after.vision_accuracy, "posterior_accuracy": after.posterior_accuracy,
        "mislabeled": mislabeled, "touched": sorted(touched),
        "patches": [dataclasses.asdict(p) for p in after.patches],
        "n_accepted": outcome.n_ok, "n_probes": len(outcome.results), **fm,
        "aborts": [r.abort.kind for r in outcome.results if r.abort is not None],
        "measurements": {truth_of[r.target.region_id]: r.measurement for r in outcome.results
                         if r.measurement is not None},
        "targets": [{"region_id": t.region_id, "point_m": list(t.point_m), "patch": truth_of[t.region_id]}
                    for t in targets],
        "seed": opts.seed,
    }
    (opts.out_dir / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary


def friction_metrics(scene: Any, smap: Any, threshold: float) -> dict[str, float]:
    """Over the surface voxels with a known truth: mean |E[mu] - true mu| and the share of voxels
    whose decision ``E[mu] < threshold`` matches the truth ``mu < threshold``, from vision alone
    and with touches."""
    vox = smap.surface_voxels()
    post = smap.query_voxels(vox, threshold)
    vis = smap.query_voxels(vox, threshold, use_touches=False)
    truth = scene.truth_at(vox * smap.config.voxel_size_m)
    ok = np.isfinite(truth["mu"])
    mu = truth["mu"][ok]
    out = {}
    for tag, q in (("vision", vis), ("touch", post)):
        m = q.mean[ok]
        out[f"{tag}_mu_abs_err"] = float(np.mean(np.abs(m - mu))) if mu.size else float("nan")
        out[f"{tag}_decision_acc"] = float(np.mean((m < threshold) == (mu < threshold))) if mu.size else float("nan")
    return out


def _format_table(ev: Any, touched: set[str], network: Sequence[str]) -> str:
    """One row per patch. ``network``: the class the segmentation network reports for each patch;
    ``vision``: the map's class from camera evidence alone (through the vision model)."""
    lines = [f"{'patch':<14}{'true class':<11}{'network':<10}{'vision':<10}{'posterior':<11}{'E[mu] +- sd':<16}"
             f"{'true mu':>8}  touched", "-" * 88]
    for p, net_cls in zip(ev.patches, network):
        mark = "yes" if p.name in touched else ""
        wrong_v = "" if p.vision_class == p.true_class else "*"
        wrong_p = "" if p.posterior_class == p.true_class else "*"
        lines.append(f"{p.name:<14}{p.true_class:<11}{net_cls:<10}{p.vision_class + wrong_v:<10}{p.posterior_class + wrong_p:<11}"
                     f"{p.mean_mu:.3f} +- {p.sd_mu:.3f}   {p.true_mu:>8.3f}  {mark}")
    lines.append("(* = not the true class)")
    return "\n".join(lines)


def _report_png(scene: Any, smap: Any, ev: Any, path: Path, targets: Sequence[Any]) -> Path:
    """A two-panel figure: posterior class and expected friction over the table, with the touches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts, q = smap.surface_query(ev.threshold)
    flat = np.abs(pts[:, 2] - scene.table_z_m) < 0.006
    pts, cls, mean = pts[flat], q.argmax[flat], q.mean[flat]
    from matplotlib.colors import ListedColormap

    from estimator.map import class_palette
    from estimator.map.export import property_range

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.0), constrained_layout=True)
    names = list(scene.class_names)
    # the class colours and the property colour range of every figure (top-down map, live view)
    cmap = ListedColormap(class_palette(len(names)).astype(float) / 255.0)
    sc0 = axes[0].scatter(pts[:, 0], pts[:, 1], c=cls, cmap=cmap, vmin=-0.5, vmax=len(names) - 0.5, s=4, marker="s")
    cb = fig.colorbar(sc0, ax=axes[0], ticks=range(len(names)))
    cb.ax.set_yticklabels(names)
    axes[0].set_title("posterior class (vision + touch)")
    vmin, vmax = property_range(smap.table)
    sc1 = axes[1].scatter(pts[:, 0], pts[:, 1], c=mean, cmap="viridis", vmin=vmin, vmax=vmax, s=4, marker="s")
    fig.colorbar(sc1, ax=axes[1], label="E[mu]")
    axes[1].set_title("expected friction coefficient")
    for ax in axes:
        for p in scene.patches:
            ax.add_patch(plt.Rectangle((p.x_min_m, p.y_min_m), p.x_max_m - p.x_min_m, p.y_max_m - p.y_min_m,
                                       fill=False, lw=0.8, ec="k"))
            ax.text(p.x_min_m + 0.006, p.y_max_m - 0.006, f"{p.class_name}\ntrue mu {p.mu:.2f}", fontsize=7,
                    va="top", bbox=dict(fc="white", ec="none", alpha=0.85, pad=1.0))
        for t in targets:
            ax.plot([t.point_m[0]], [t.point_m[1]], "r*", ms=10, mec="white", mew=0.6)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle("feelit demo: red stars = touches; black boxes = the patches, with their true class and true mu; "
                 "white = no table surface seen (boxes standing on the table)", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
