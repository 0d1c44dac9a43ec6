"""Where to touch: the planner against a random reachable choice and the ground-truth heuristic, and the
cost of a plan.

1. The demo's scene (``feelit demo``: seeds 0-4, 10 views at 320x240, the SegNet stand-in that
   mislabels some patches, the calibrated vision model fitted on held-out renders), mapped once per
   seed; then K = 3, 6 and 9 touches chosen by

   * ``planner``: :func:`estimator.map.plan.plan_touches` with its defaults (what ``feelit plan``
     and the demo run: the decision plus 0.5 voxels per nat of class information), re-planned
     after each touch; the region is the map's segment at the target
     (:meth:`SemanticMap.select_segment`, default :class:`RegionConfig`);
   * ``planner cw=W`` (``--class-weights W,...``): the same planner with another weight of the
     class information: ``W`` voxels of gain per nat of expected class-entropy reduction
     (``PlanConfig.class_weight``, :func:`estimator.plan.touch_value`; 0: the decision alone);
   * ``random``: a uniformly random target among the planner's valid candidates (reachable,
     tool-facing, the drag on one segment), the same region rule;
   * ``ground truth``: the demo's former heuristic, which knows where the patches are: the
     patches whose vision-only decision and class are least certain at their centres
     (``feelit.demo.choose_targets``), each touched over its true extent (the surface voxels of
     the patch: ground truth regions). A reference, not a method.

   A touch is simulated without the arm: the measurement is the true ``mu`` of the scene item under
   the target (``TableScene.truth_at``) plus Gaussian noise of sd ``--probe-sd`` (0.01 by default:
   an assumed static-coefficient error of the probe at 10 N, of the order of the mock cell's
   measured error in ``bench_probe.py``), clipped to the table's valid range.
   Scores over the surface voxels with a known truth: class accuracy (posterior argmax = true
   class), mean ``|E[mu] - true mu|`` and decision accuracy (``E[mu] < 0.25`` agrees with
   ``true mu < 0.25``).

2. The cost of one plan over a map of about 100,000 surface voxels (a larger table at 5 mm voxels,
   noise-free depth), median of a few runs.

``--quick``: one seed, 5 views at 160x120, and a map of about 25,000 voxels for the cost. Figures are
measured on a shared machine; say so when quoting them.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import numpy as np

STRATEGIES = ("planner", "random", "ground truth")


def build(seed: int, views: int, size: tuple[int, int]) -> tuple[Any, Any, Any]:
    """(table, scene, map) of the demo's scene for ``seed``."""
    from estimator import MaterialTable
    from estimator.map import Frame, MapConfig, SemanticMap
    from feelit.demo import DemoOptions, _fit_vision_model
    from mock_hw.scene import Camera, TableScene
    from mock_hw.segnet import SegNet, SegNetConfig

    table = MaterialTable.builtin("friction")
    scene = TableScene(table, seed=seed)
    seg_cfg = SegNetConfig(seed=seed)
    net = SegNet(scene, seg_cfg)
    vision = _fit_vision_model(table, TableScene, SegNet, seg_cfg, DemoOptions(seed=seed))
    smap = SemanticMap(table, MapConfig(), vision=vision)
    cam = Camera.default(*size)
    for i, pose in enumerate(scene.views(views)):
        r = scene.render(pose, cam, view_index=i)
        smap.integrate(Frame(r.color, r.depth, r.intrinsics, r.pose, net.predict(r)))
    return table, scene, smap


def fork(smap: Any) -> Any:
    """A copy of a map that touches do not share (the grid is shared, read only; the touch history
    is copied on write by ``SemanticMap.touch``)."""
    m = type(smap).__new__(type(smap))
    m.__dict__.update(smap.__dict__)
    m.touches = list(smap.touches)
    return m


def scores(scene: Any, smap: Any, threshold: float) -> tuple[float, float, float]:
    """(class accuracy, mean |E[mu] - true mu|, decision accuracy) over the surface voxels with a truth."""
    pts, q = smap.surface_query(threshold)
    truth = scene.truth_at(pts)
    ok = truth["class_index"] >= 0
    mu = truth["mu"][ok]
    m = q.mean[ok]
    return (float(np.mean(q.argmax[ok] == truth["class_index"][ok])), float(np.mean(np.abs(m - mu))),
            float(np.mean((m < threshold) == (mu < threshold))))


def measure(scene: Any, table: Any, point: Any, sd: float, rng: np.random.Generator) -> float | None:
    """A simulated touch at ``point``: the item's true mu plus N(0, sd^2), clipped to the valid range."""
    mu = float(scene.truth_at(np.asarray(point, dtype=np.float64)[None, :], tol_m=0.01)["mu"][0])
    if not np.isfinite(mu):
        return None
    lo, hi = table.valid_range
    return float(np.clip(mu + sd * rng.normal(), lo, hi))


def strategies(class_weights: tuple[float, ...]) -> tuple[str, ...]:
    return ("planner", *(f"planner cw={w:g}" for w in class_weights), "random", "ground truth")


def run_seed(seed: int, ks: tuple[int, ...], views: int, size: tuple[int, int], sd: float,
             threshold: float, class_weights: tuple[float, ...] = ()) -> dict[str, list[tuple[float, float, float]]]:
    """Scores per strategy: [vision alone, after ks[0] touches, after ks[1] ...]."""
    from estimator.map.plan import PlanConfig, plan_touches
    from estimator.map.select import RegionConfig
    from feelit.demo import choose_targets
    from mock_hw.scene import evaluate_map
    from probe.config import ProbeConfig

    from feelit.regions import plan_config, target_validator

    table, scene, smap = build(seed, views, size)
    cfg = ProbeConfig()
    pc: PlanConfig = plan_config(cfg)
    valid = target_validator(cfg)
    rc = RegionConfig()
    base = scores(scene, smap, threshold)
    out: dict[str, list[tuple[float, float, float]]] = {}
    kmax = max(ks)
    names = strategies(class_weights)
    for strat in names:
        # the same measurement noise stream for every planner variant and the base strategies
        rng = np.random.default_rng([seed, STRATEGIES.index(strat) if strat in STRATEGIES else 0])
        cw = float(strat.split("cw=")[1]) if "cw=" in strat else pc.class_weight
        m = fork(smap)
        row = [base]
        if strat == "ground truth":
            ev = evaluate_map(scene, m, threshold)
            picks = choose_targets(ev, kmax, threshold)
        for j in range(kmax):
            if strat.startswith("planner"):
                plan = plan_touches(m, threshold, region=rc, config=dataclasses.replace(pc, class_weight=cw),
                                    valid=valid)
                if not plan.candidates:
                    break
                point, region = plan.candidates[0].point_m, plan.candidates[0].region
            elif strat == "random":
                plan = plan_touches(m, threshold, region=rc, config=PlanConfig(drag_m=pc.drag_m, max_candidates=1),
                                    valid=valid)
                if plan.pool_m.shape[0] == 0:
                    break
                point = plan.pool_m[rng.integers(plan.pool_m.shape[0])]
                region = m.select_segment(point, rc, labels=plan.labels)
            else:
                if j >= len(picks):
                    break
                p = scene.patches[picks[j]]
                point = (*p.center_m, scene.table_z_m)
                vox = m.surface_voxels()
                sel = scene.truth_at(vox * m.config.voxel_size_m)["patch_id"] == picks[j]
                from estimator.map import Region

                region = Region.of_voxels(vox[sel], m.config.voxel_size_m, "truth", point)
            psi = measure(scene, table, point, sd, rng)
            if psi is not None and len(region):
                m.touch(region, psi)
            if j + 1 in ks:
                row.append(scores(scene, m, threshold))
        while len(row) < len(ks) + 1:
            row.append(row[-1])
        out[strat] = row
    return out


def plan_cost(quick: bool, repeats: int) -> tuple[int, float]:
    """(surface voxels, median seconds of one plan) over a large table at 5 mm voxels."""
    from estimator import MaterialTable
    from estimator.map import Frame, MapConfig, SemanticMap
    from estimator.map.plan import plan_touches
    from mock_hw.scene import Camera, TableScene, default_patches
    from mock_hw.segnet import SegNet, SegNetConfig

    table = MaterialTable.builtin("friction")
    size = (0.25, 0.4) if quick else (0.5, 0.8)
    scene = TableScene(table, patches=default_patches(table, seed=0, size_m=size), boxes=[], depth_noise=False, seed=0)
    net = SegNet(scene, SegNetConfig(seed=0))
    smap = SemanticMap(table, MapConfig(voxel_size_m=0.005, block_count=20000))
    cam = Camera.default(640, 480)
    for i, pose in enumerate(scene.views(12, radius_m=0.6 * 4 * size[0], height_m=2.4 * 4 * size[0] / 2.0)):
        r = scene.render(pose, cam, view_index=i)
        smap.integrate(Frame(r.color, r.depth, r.intrinsics, r.pose, net.predict(r)))
    n = smap.surface_voxels().shape[0]
    plan_touches(smap, 0.25)  # warm-up (imports, KD-tree)
    ts = []
    for _ in range(repeats):
        smap._surface = None  # a fresh snapshot each time: a plan after a new frame pays for it
        t0 = time.perf_counter()
        plan_touches(smap, 0.25)
        ts.append(time.perf_counter() - t0)
    return n, float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one seed, small images, a smaller cost map")
    ap.add_argument("--seeds", type=int, default=5, help="demo scene seeds 0..N-1 [5]")
    ap.add_argument("--probe-sd", type=float, default=0.01, help="simulated measurement noise sd [0.01]")
    ap.add_argument("--threshold", type=float, default=0.25)
    ap.add_argument("--class-weights", default="", metavar="W,...",
                    help="also run the planner with these weights of class information (voxels per nat; 0: "
                         "the decision alone)")
    ap.add_argument("--no-cost", action="store_true", help="skip the plan-cost measurement")
    args = ap.parse_args()
    try:
        cws = tuple(float(w) for w in args.class_weights.split(",") if w.strip())
    except ValueError:
        raise SystemExit(f"--class-weights {args.class_weights!r}: expected numbers, e.g. 0.5,1") from None
    names = strategies(cws)
    ks = (3, 6, 9)
    seeds = range(1) if args.quick else range(args.seeds)
    views, size = ((5, (160, 120)) if args.quick else (10, (320, 240)))
    rows: dict[str, list[list[tuple[float, float, float]]]] = {s: [] for s in names}
    t0 = time.perf_counter()
    for seed in seeds:
        res = run_seed(seed, ks, views, size, args.probe_sd, args.threshold, cws)
        for s in names:
            rows[s].append(res[s])
    print(f"demo scene, seeds {list(seeds)}, {views} views at {size[0]}x{size[1]}, simulated touches "
          f"(true mu + N(0, {args.probe_sd:g}^2)); means over seeds ({time.perf_counter() - t0:.0f} s):")
    head = ["vision"] + [f"K={k}" for k in ks]
    w = max(14, max(len(s) for s in names) + 1)
    print(f"{'strategy':<{w}}" + "".join(f"{'class acc ' + h:>17}" for h in head)
          + "".join(f"{'|E-mu| ' + h:>15}" for h in head) + "".join(f"{'decision ' + h:>16}" for h in head))
    for s in names:
        a = np.array(rows[s])  # (seeds, 1 + len(ks), 3)
        mean = a.mean(axis=0)
        print(f"{s:<{w}}" + "".join(f"{mean[i, 0]:17.3f}" for i in range(len(head)))
              + "".join(f"{mean[i, 1]:15.4f}" for i in range(len(head)))
              + "".join(f"{mean[i, 2]:16.3f}" for i in range(len(head))))
    k6 = 1 + ks.index(6)
    for s in names[:-1]:
        a, g = np.array(rows[s]), np.array(rows["ground truth"])
        print(f"{s} - ground truth at K=6: class accuracy {100 * (a[:, k6, 0] - g[:, k6, 0]).mean():+.1f} pp, "
              f"decision accuracy {100 * (a[:, k6, 2] - g[:, k6, 2]).mean():+.1f} pp")
    if args.no_cost:
        return
    n, t = plan_cost(args.quick, 2 if args.quick else 3)
    print(f"plan over a {n:,}-voxel map: {t:.2f} s (median; segments, normals, 48 candidates valued)")


if __name__ == "__main__":
    main()
