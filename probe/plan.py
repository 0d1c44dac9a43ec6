"""The planner (:mod:`estimator.map.plan`) seen through a probe config: the drag a touch makes, the
config's target check as the planner's ``valid``, and the best touch now as a probe ``Target``.

Shared by ``feelit plan``, ``feelit demo``, ``feelit probe --auto`` and the replay of a session's
plans (:mod:`probe.replay.map_rebuild`), so a replay recomputes the very plan the session ran.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .config import ProbeConfig, Target

__all__ = ["plan_config", "target_validator", "plan_next", "describe_plan"]


def plan_config(cfg: ProbeConfig, **kw: Any) -> Any:
    """A :class:`~estimator.map.plan.PlanConfig` whose drag is the probe config's (direction projected on a
    +z surface, times its length)."""
    from estimator.map.plan import PlanConfig

    _, t1, _ = cfg.frame(Target((0.0, 0.0, 0.0)))
    drag = np.asarray(t1, dtype=np.float64) * cfg.drag.length_mm * 1e-3
    return PlanConfig(drag_m=tuple(float(v) for v in drag), **kw)


def target_validator(cfg: ProbeConfig) -> Any:
    """``valid(point_m, normal)`` by the probe config: True when ``cfg.validate`` accepts the target
    (workspace box, reach, geometry), else a ``ValueError`` from it."""

    def valid(point: Sequence[float], normal: Sequence[float]) -> bool:
        cfg.validate(Target(tuple(point), tuple(normal)))  # type: ignore[arg-type]
        return True

    return valid


def plan_next(smap: Any, cfg: ProbeConfig, threshold: float, region: Any, index: int,
              class_weight: float | None = None) -> tuple[Any, Any]:
    """The planner's best touch on ``smap`` now: ``(Target named plan<index>, estimator.map.plan.Candidate)``,
    or ``(None, None)`` when no candidate is valid. ``class_weight``: the planner's weight of class
    information (None: :class:`~estimator.map.plan.PlanConfig`'s default)."""
    from estimator.map.plan import plan_touches

    kw = {} if class_weight is None else {"class_weight": float(class_weight)}
    plan = plan_touches(smap, threshold, region=region, config=plan_config(cfg, **kw), valid=target_validator(cfg))
    if not plan.candidates:
        return None, None
    best = plan.candidates[0]
    return Target(best.point_m, best.normal, region_id=f"plan{index}"), best


def describe_plan(target: Any, cand: Any) -> str:
    """One line for a planned touch (:func:`plan_next`'s pair): the expected wrong decisions before
    and after, the class information, the gain, the point, the class and the region it updates."""
    from estimator.map.select import describe_region

    return (f"plan {target.region_id}: expected wrong decisions {cand.err_now:.1f} -> {cand.err_after:.1f} voxels, "
            f"class information {cand.class_gain:.0f} voxel-nats (gain {cand.gain:.1f}) at "
            f"{[round(v, 3) for v in target.point_m]} on {cand.class_name}; updates "
            f"{describe_region(cand.region, target.point_m)}")
