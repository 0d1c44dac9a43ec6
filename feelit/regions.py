"""What ``feelit probe``, ``feelit plan`` and ``feelit demo`` share about touch regions and plans: the
``--region-*`` flags (how a touch's region is cut from the map, :class:`estimator.map.select.RegionConfig`;
the defaults here are its defaults); the planner's settings from a probe config and the probe config's
target check as the planner's ``valid`` live in :mod:`probe.plan` (replay recomputes plans with them)."""
from __future__ import annotations

import argparse
from typing import Any

from probe.plan import plan_config, target_validator  # noqa: F401  (re-exported: feelit plan, bench_plan)

__all__ = ["add_region_arguments", "add_config_arguments", "region_config", "plan_config", "target_validator"]


def add_config_arguments(p: Any, what: str = "workspace, drag") -> None:
    """``--config``, ``--workspace`` and ``--set``: the probe config of ``feelit plan`` and ``feelit look``."""
    p.add_argument("--config", metavar="FILE", help=f"probe config TOML ({what}) [the shipped defaults]")
    p.add_argument("--workspace", metavar="X0,Y0,Z0,X1,Y1,Z1", help="the box the TCP must stay in (base frame, m)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a probe config value (repeatable)")


def _off_or_float(text: str) -> float | None:
    if str(text).strip().lower() in ("off", "none"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'off', got {text!r}") from None
    return v


def add_region_arguments(p: argparse.ArgumentParser) -> None:
    """The ``--region-*`` flags: how a touch's region is cut from the map (defaults: ``RegionConfig``)."""
    g = p.add_argument_group("touch region (with a map: the map's own segment at the contact)")
    g.add_argument("--region-radius", type=float, default=0.2, metavar="M",
                   help="a touch updates its segment only within this distance of the contact (m) [0.2]")
    g.add_argument("--region-colour-tol", type=_off_or_float, default=0.12, metavar="X",
                   help="neighbouring voxels join when their fused colours differ by at most X (RGB distance, "
                        "0-1 scale) or 'off' [0.12]")
    g.add_argument("--region-normal-deg", type=_off_or_float, default=20.0, metavar="DEG",
                   help="... and their surface normals by at most DEG degrees, or 'off' [20]")
    g.add_argument("--region-any-class", action="store_true",
                   help="join neighbours the network labelled differently (colour and normals only)")
    g.add_argument("--region-min-voxels", type=int, default=20, metavar="N",
                   help="segments smaller than this are not offered to the planner [20]")


def region_config(args: argparse.Namespace) -> Any:
    """The :class:`~estimator.map.select.RegionConfig` of the ``--region-*`` flags (``ValueError`` if bad)."""
    from estimator.map.select import RegionConfig

    try:
        return RegionConfig(radius_m=args.region_radius, colour_tol=args.region_colour_tol,
                            normal_tol_deg=args.region_normal_deg, same_class=not args.region_any_class,
                            min_voxels=args.region_min_voxels)
    except ValueError as e:
        raise ValueError(f"--region-*: {e}") from None
