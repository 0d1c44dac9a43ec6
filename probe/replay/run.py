"""``run_replay``: every recomputer over one open log, and the list of recomputers ``feelit replay`` runs.

A new recomputer is a :class:`~probe.replay.base.Recomputer` object in a module of this
package; add it to :data:`RECOMPUTERS` by import (no names resolved at run time, so grep and
an import checker can follow every one).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Mapping, Sequence

from . import beliefs, map_touches, probe_results, wrench_filter
from .base import OverrideError, Recomputer, ReplayReport

__all__ = ["RECOMPUTERS", "run_replay"]

log = logging.getLogger(__name__)

#: what ``feelit replay`` recomputes, in report order
RECOMPUTERS: tuple[Recomputer, ...] = (
    wrench_filter.RECOMPUTER,  # the live low-passed wrench
    probe_results.RESULT_RECOMPUTER,  # every probe's /probe/result
    probe_results.FRICTION_RECOMPUTER,  # every probe's per-sample /probe/friction trace
    beliefs.RECOMPUTER,  # the estimator's answers for the touched regions
    map_touches.RECOMPUTER,  # the map's touched-voxel beliefs after each touch
    probe_results.TRACES,  # plots only: per-probe Fn/Ft/mu traces, phases shaded
)


def run_replay(reader: Any, overrides: Mapping[str, str] | None = None, out_dir: Path | None = None,
               recomputers: Sequence[Recomputer] | None = None) -> ReplayReport:
    """Run every recomputer (default :data:`RECOMPUTERS`) on an open log; plots into ``out_dir`` when given."""
    overrides = dict(overrides or {})
    recs = list(RECOMPUTERS if recomputers is None else recomputers)
    claimed = {k for k in overrides for r in recs if any(k.startswith(p) for p in r.prefixes)}
    unknown = sorted(set(overrides) - claimed)
    if unknown:
        known = sorted({p for r in recs for p in r.prefixes})
        raise OverrideError(f"no recomputer reads {', '.join(unknown)} (known sections: {', '.join(known) or 'none'})")
    for r in recs:
        if r.check is not None and any(k.startswith(p) for k in overrides for p in r.prefixes):
            try:
                r.check(reader, overrides)
            except OverrideError:
                raise
            except ValueError as e:  # unusable input: fn will report it
                log.debug("%s: override check skipped: %s", r.name, e)
    rep = ReplayReport()
    if hasattr(reader, "load"):
        # decode every high-rate stream in one pass over the file; recomputers then read arrays
        reader.load(list(reader.topics))
    for r in recs:
        try:
            rep.comparisons.extend(r.fn(reader, overrides))
        except OverrideError:
            raise
        except ValueError as e:  # unusable input for this recomputer: report, keep going
            rep.problems.append(f"{r.name}: {e}")
    if out_dir is not None:
        import matplotlib

        matplotlib.use("Agg")
        out_dir.mkdir(parents=True, exist_ok=True)
        for r in recs:
            if r.plot is None:
                continue
            try:
                rep.plots.extend(r.plot(reader, overrides, out_dir))
            except ValueError as e:
                rep.problems.append(f"{r.name} plot: {e}")
    return rep
