"""``feelit plan``: where to touch next on a semantic map, by the value of one touch for the decision.

::

    feelit plan --map DIR [--n K] [--threshold T] [--out targets.toml] [--config probe.toml]
                [--workspace X0,Y0,Z0,X1,Y1,Z1] [--set SECTION.KEY=VALUE] [--region-radius M] ...

Ranks candidate touches by the expected reduction in the number of surface voxels whose decision
``E[mu] < T`` is wrong, plus ``--class-weight`` voxels per nat of expected class information
(:mod:`estimator.plan`, :mod:`estimator.map.plan`), over reachable,
tool-facing, workspace-valid target points (the probe config's ``validate``: the workspace box and
the motion's geometry), prints them with their gain and the region each touch would update, and
writes the best K as a targets file that ``feelit probe --targets`` reads (:mod:`probe.targets`).
The ``--region-*`` flags (shared with ``feelit probe``) set how a touch's region is cut from the
map (:class:`estimator.map.select.RegionConfig`).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, Sequence

from .regions import add_config_arguments, add_region_arguments, plan_config, region_config, target_validator

__all__ = ["register", "plan_cmd", "write_targets", "format_candidates"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "plan", help="rank where to touch next on a map by the value of one touch; write a targets file",
        description="Rank candidate touches on a semantic map by the expected reduction in wrong E[mu] < threshold "
                    "decisions over the surface, restricted to reachable, tool-facing, workspace-valid points, and "
                    "write the best as a targets file for `feelit probe --targets`.")
    p.add_argument("--map", required=True, metavar="DIR", help="a saved semantic map (feelit map build / probe)")
    p.add_argument("--n", type=int, default=3, metavar="K", help="targets to write [3]")
    p.add_argument("--threshold", type=float, default=None, help="decision threshold on E[mu] [the table's, else 0.25]")
    p.add_argument("--out", metavar="FILE.toml", help="write the best K as a targets file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.add_argument("--table", default="friction", help="material table: friction, or a TOML file [friction]")
    add_config_arguments(p)
    p.add_argument("--max-tilt-deg", type=float, default=10.0, metavar="DEG",
                   help="a target's surface normal within DEG of +z (the probe presses down) [10]")
    p.add_argument("--spacing", type=float, default=0.05, metavar="M", help="candidate spacing on a segment (m) [0.05]")
    p.add_argument("--candidates", type=int, default=48, metavar="N",
                   help="candidates valued (the N with the most expected wrong decisions in their region) [48]")
    p.add_argument("--class-weight", type=float, default=0.5, metavar="W",
                   help="voxels of gain per nat of expected class information (0: the decision alone) [0.5]")
    p.add_argument("--show", type=int, default=10, metavar="N", help="candidates printed [10]")
    add_region_arguments(p)
    p.set_defaults(func=plan_cmd)


def format_candidates(plan: Any, n: int, table_symbol: str = "mu") -> str:
    """The plan as text: the surface's expected wrong decisions, then one line per candidate."""
    pct = 100.0 * plan.err_total / max(plan.n_surface, 1)
    left = ", ".join(f"{k} {v}" for k, v in plan.rejected.items() if v) or "none"
    lines = [f"surface: {plan.n_surface} voxels, expected wrong decisions E[{table_symbol}] < {plan.threshold:g} now: "
             f"{plan.err_total:.1f} ({pct:.1f}%)",
             f"candidates valued: {len(plan.candidates)}; candidate cells left out: {left}",
             f"{'rank':<5}{'gain':>7}{'now':>8}{'after':>8}{'nats':>8}  {'class':<10}{'P<T':>5}  {'E[psi]':>6}  "
             f"{'target point (m)':<26} region"]
    for i, c in enumerate(plan.candidates[:n]):
        pt = "[" + ", ".join(f"{v:.3f}" for v in c.point_m) + "]"
        nats = f"{c.class_gain:8.1f}" if c.class_gain else f"{'-':>8}"  # not computed at --class-weight 0
        lines.append(f"{i:<5}{c.gain:7.1f}{c.err_now:8.1f}{c.err_after:8.1f}{nats}  {c.class_name:<10}"
                     f"{c.prob_below:5.2f}  "
                     f"{c.psi_mean:6.3f}  {pt:<26} {c.describe()}")
    return "\n".join(lines)


def write_targets(path: str | Path, candidates: Sequence[Any], overwrite: bool = False) -> Path:
    """Write candidates as a ``[[target]]`` TOML file (:mod:`probe.targets` format), names ``plan0``..."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise ValueError(f"--out {p} exists (pass --overwrite or another name)")
    if not p.parent.is_dir():
        raise ValueError(f"--out {p}: folder {p.parent} does not exist")
    rows = ["# written by `feelit plan`: the best touches by expected reduction of wrong decisions "
            "(plus class information)", ""]
    for i, c in enumerate(candidates):
        rows += ["[[target]]", f'name = "plan{i}"',
                 "point_m = [" + ", ".join(repr(round(float(v), 4)) for v in c.point_m) + "]",
                 "normal = [" + ", ".join(repr(round(float(v), 4)) for v in c.normal) + "]",
                 f"# gain {c.gain:.2f} voxels, {c.class_name}, region {c.describe()}", ""]
    p.write_text("\n".join(rows))
    return p


def plan_cmd(args: argparse.Namespace) -> int:
    from estimator import MaterialTable
    from estimator.map import SemanticMap
    from estimator.map.plan import plan_touches
    from probe.config import load_config

    from .cell import parse_overrides as _overrides, parse_workspace as _workspace

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.show < 0:
        raise ValueError(f"--show must be >= 0, got {args.show}")
    if args.out and Path(args.out).suffix != ".toml":
        raise ValueError(f"--out {args.out}: a targets file ends in .toml")
    if args.out and Path(args.out).exists() and not args.overwrite:
        raise ValueError(f"--out {args.out} exists (pass --overwrite or another name)")
    rc = region_config(args)
    overrides = _overrides(args.overrides)
    if args.workspace:
        overrides.update(_workspace(args.workspace))
    cfg = load_config(args.config, overrides)
    table = MaterialTable.builtin(args.table)
    thr = args.threshold if args.threshold is not None else (table.decision.threshold if table.decision else 0.25)
    if not math.isfinite(thr):
        raise ValueError(f"--threshold must be finite, got {args.threshold}")
    pc = plan_config(cfg, max_tilt_deg=args.max_tilt_deg, spacing_m=args.spacing, max_candidates=args.candidates,
                     class_weight=args.class_weight)
    smap = SemanticMap.load(args.map, table)
    plan = plan_touches(smap, thr, region=rc, config=pc, valid=target_validator(cfg))
    print(format_candidates(plan, args.show, table.symbol))
    if not plan.candidates:
        print("no valid candidate: nothing to write (check the workspace box, --max-tilt-deg and the map)")
        return 1 if args.out else 0
    best = plan.best(args.n)
    print(f"best {len(best)}: " + ", ".join(f"plan{i} gain {c.gain:.1f}" for i, c in enumerate(best)))
    if args.out:
        print(f"targets written to {write_targets(args.out, best, args.overwrite)} (feelit probe --targets)")
    return 0
