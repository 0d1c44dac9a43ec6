"""Replay recomputer for the estimator's answers (``/estimator/belief``).

Each logged answer carries its inputs (the region's vision prior, the probes whose
measurements it used, the threshold and prior parameters). Replay recomputes the
measurements from the raw streams (:func:`probe.replay.probe_results.friction_from_log`, the
same extraction the live path ran), then the answer with
:func:`probe.answer.region_answer` and the logged material table and vision model,
and compares probabilities, mean, sd, P(below) and log evidence bit for bit.

Overrides: ``probe.*`` (they change the measurements), ``estimator.threshold``,
``estimator.kappa0``, ``estimator.strength``, ``estimator.vision=dirichlet`` and
``estimator.table=NAME`` (a builtin table name as :meth:`estimator.MaterialTable.builtin`
takes it, ``friction`` or ``doors``, or a TOML file) in place of the logged table.  The
logged priors are Dirichlet counts over the logged table's classes, so the replacement
must have the same class names (any order; it is reordered to the logged one).
With an override the comparisons report differences instead of failing ``--check``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from estimator import MaterialTable
from estimator.vision import VisionModel

from probe.answer import RegionAnswer, answer_from_message, region_answer, table_from_metadata, vision_from_metadata
from probe.record import BELIEF_TOPIC, decoded

from .base import Comparison, OverrideError, Recomputer, save_figure, section
from .probe_results import cached_friction

__all__ = ["RECOMPUTER", "recompute_beliefs", "plot_beliefs", "belief_figures", "touches", "override_table", "Settings", "settings"]


def _num(overrides: Mapping[str, str], key: str) -> float | None:
    if key not in overrides:
        return None
    try:
        v = float(overrides[key])
    except ValueError:
        raise OverrideError(f"--set {key}={overrides[key]!r}: not a number") from None
    if not math.isfinite(v):
        raise OverrideError(f"--set {key}: must be finite")
    return v


def _eq(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def override_table(value: str, logged: MaterialTable) -> MaterialTable:
    """The ``--set estimator.table=VALUE`` table, in the logged table's class order
    (OverrideError, one line, if it cannot be loaded or its classes are not the logged ones)."""
    if not value:
        raise OverrideError("--set estimator.table: empty (use friction, doors or a .toml path)")
    try:
        table = MaterialTable.builtin(value)
    except (ValueError, OSError) as e:
        raise OverrideError(f"--set estimator.table={value}: {e}") from None
    if set(table.names) != set(logged.names):
        missing = [n for n in logged.names if n not in table.names]
        extra = [n for n in table.names if n not in logged.names]
        what = "; ".join(x for x in (f"missing {', '.join(missing)}" if missing else "",
                                     f"not logged {', '.join(extra)}" if extra else "") if x)
        raise OverrideError(f"--set estimator.table={value}: table {table.name!r} has other classes than the "
                            f"logged table {logged.name!r} ({what}); the logged priors are over the logged classes")
    return table if table.names == logged.names else table.subset(logged.names)


@dataclass(frozen=True)
class Settings:
    """What the logged answers are recomputed with: the logged inputs with the overrides applied."""

    logged_table: MaterialTable
    table: MaterialTable
    vision: VisionModel | None
    probe_sets: dict[str, str]
    threshold: float | None
    kappa0: float | None
    strength: float | None
    overridden: bool


def settings(meta: Mapping[str, Mapping[str, str]], overrides: Mapping[str, str]) -> Settings:
    logged_table = table_from_metadata(meta["material_table"])
    vision = vision_from_metadata(meta["vision_model"]) if "vision_model" in meta else None
    probe_sets = section(overrides, "probe.")
    thr, k0, st = (_num(overrides, f"estimator.{k}") for k in ("threshold", "kappa0", "strength"))
    known = {"estimator.threshold", "estimator.kappa0", "estimator.strength", "estimator.vision", "estimator.table"}
    unknown = sorted(k for k in overrides if k.startswith("estimator.") and k not in known)
    if unknown:
        raise OverrideError(f"--set {unknown[0]}: replay sets only {', '.join(sorted(known))}")
    vis_over = overrides.get("estimator.vision")
    if vis_over is not None and vis_over != "dirichlet":
        raise OverrideError("--set estimator.vision: only 'dirichlet' (the seed's model) can be set in replay")
    if vis_over == "dirichlet":
        vision = None
    table_over = overrides.get("estimator.table")
    table = logged_table if table_over is None else override_table(table_over, logged_table)
    overridden = bool(probe_sets) or any(v is not None for v in (thr, k0, st, vis_over, table_over))
    return Settings(logged_table, table, vision, probe_sets, thr, k0, st, overridden)


def _answer(reader: Any, s: Settings, m: Any) -> RegionAnswer | str:
    """The recomputed answer of one logged belief message, or why there is none."""
    try:
        ms = [cached_friction(reader, int(p), s.probe_sets or None).measurement for p in m.probe_ids]
    except ValueError as e:
        return f"cannot recompute: {e}"
    if any(x is None for x in ms):
        return "a probe no longer yields a measurement"
    try:
        if s.overridden:
            return region_answer(s.table, m.prior_alpha, ms, m.probe_ids, region_id=m.region_id,
                                 threshold=m.threshold if s.threshold is None else s.threshold,
                                 kappa0=m.kappa0 if s.kappa0 is None else s.kappa0,
                                 strength=m.strength if s.strength is None else s.strength,
                                 n_voxels=m.n_voxels, vision=s.vision)
        return answer_from_message(m, s.table, ms, s.vision)
    except ValueError as e:  # e.g. a measurement outside an override table's valid range
        return f"cannot recompute: {e}"


def touches(n: int) -> str:
    """``"1 touch"``, ``"3 touches"``."""
    return f"{n} touch" if n == 1 else f"{n} touches"


def _values(vs: Any) -> str:
    """Up to four measured values, 3 decimals (``"0.412, 0.398 and 2 more"``)."""
    vs = [float(v) for v in vs]
    head = ", ".join(f"{v:.3f}" for v in vs[:4])
    return head + (f" and {len(vs) - 4} more" if len(vs) > 4 else "")


def recompute_beliefs(reader: Any, overrides: Mapping[str, str]) -> list[Comparison]:
    if not reader.has_topic(BELIEF_TOPIC):
        return []
    meta = reader.metadata()
    if "material_table" not in meta:
        return [Comparison("estimator beliefs", "logged", None, False, "no material_table metadata in the log")]
    s = settings(meta, overrides)
    overridden = s.overridden
    out: list[Comparison] = []
    for rec in decoded(reader, BELIEF_TOPIC):
        m = rec.msg
        name = f"belief {m.region_id} after {touches(len(m.measurements))}"
        ans = _answer(reader, s, m)
        if isinstance(ans, str):
            logged = f"E={m.property_mean[0]:.6g}" if ans.startswith("a probe") else "logged"
            out.append(Comparison(name, logged, "no measurement" if ans.startswith("a probe") else None, False, ans,
                                  overridden))
            continue
        diffs = []
        if tuple(ans.measurements) != tuple(m.measurements):
            diffs.append("measurements")
        if len(ans.after) != len(m.probabilities) or not all(_eq(a, b) for a, b in zip(ans.after, m.probabilities)):
            diffs.append("probabilities")
        for label, a, b in (("mean", ans.mean, m.property_mean[0]), ("sd", ans.sd, m.property_sd[0]),
                            ("prob_below", ans.prob_below, m.prob_below), ("log_evidence", ans.log_evidence,
                                                                          m.log_evidence)):
            if not _eq(a, b):
                diffs.append(label)
        lt = s.logged_table
        detail = ("probabilities, mean, sd, P(below), log evidence bit-equal" if not diffs else
                  "differs: " + ", ".join(diffs) + f" (E {ans.mean - m.property_mean[0]:+.3g})")
        if s.table is not lt:
            detail += f"; table {s.table.name!r} ({s.table.source or 'override'})"
        out.append(Comparison(
            name, f"{lt.names[max(range(lt.k), key=lambda i: m.probabilities[i])]} E={m.property_mean[0]:.6g}",
            f"{ans.best_class} E={ans.mean:.6g}", not diffs, detail, overridden))
    return out


def belief_figures(reader: Any, overrides: Mapping[str, str]) -> Iterator[tuple[str, Any]]:
    """Per logged answer, ``(file name, figure)``: prior and posterior predictive densities of the
    property (the seed's Fig. 6 / 9 style) with the measurements and the threshold, and the class
    probabilities before and after. With overrides, the recomputed prior, posterior and
    measurements (override table, recomputed extraction, ...) are drawn dashed beside the logged
    ones. Each figure is laid out; the caller saves or closes it."""
    import matplotlib.pyplot as plt

    from estimator import RegionBelief

    if not reader.has_topic(BELIEF_TOPIC) or "material_table" not in reader.metadata():
        return
    meta = reader.metadata()
    st = settings(meta, overrides)
    table = st.logged_table
    sym = table.symbol
    vision = vision_from_metadata(meta["vision_model"]) if "vision_model" in meta else None
    both = np.concatenate([table.mean, st.table.mean]), np.concatenate([table.std, st.table.std])
    lo = float(np.min(both[0] - 4 * both[1]))
    hi = float(np.max(both[0] + 4 * both[1]))
    if table.valid_range[0] > -math.inf:
        lo = max(lo, table.valid_range[0])
    x = np.linspace(lo, hi, 600)
    for n, rec in enumerate(decoded(reader, BELIEF_TOPIC)):
        m = rec.msg
        prior = RegionBelief.from_vision(table, np.asarray(m.prior_alpha), m.kappa0, m.strength, vision=vision)
        post = prior.touch_many(np.asarray(m.measurements)) if m.measurements else prior
        again = _answer(reader, st, m) if st.overridden else None
        re_prior = re_post = None
        if isinstance(again, RegionAnswer):
            re_prior = RegionBelief.from_vision(st.table, again.prior_alpha, again.kappa0, again.strength,
                                                vision=st.vision)
            re_post = re_prior.touch_many(np.asarray(again.measurements))
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2, 1]})
        ax.plot(x, prior.pdf(x), gid="prior", label="prior (vision)", color="0.5")
        ax.plot(x, post.pdf(x), gid="posterior", label=f"posterior ({touches(len(m.measurements))})", color="C0")
        for i, v in enumerate(m.measurements):
            ax.axvline(v, color="C3", lw=1, ls="--", gid="measurement", label=(f"measured {sym}: {_values(m.measurements)}"
                                                            if i == 0 else None))
        if re_prior is not None and re_post is not None and isinstance(again, RegionAnswer):
            re_prior_pdf = re_prior.pdf(x)
            if not np.array_equal(re_prior_pdf, prior.pdf(x)):  # e.g. another table; else it hides under the prior
                ax.plot(x, re_prior_pdf, label="recomputed prior (--set)", color="0.5", ls="--")
            ax.plot(x, re_post.pdf(x), gid="recomputed posterior", label=f"recomputed posterior ({touches(len(again.measurements))})",
                    color="C1", ls="--")
            same = tuple(again.measurements) == tuple(m.measurements)
            for i, v in enumerate(again.measurements):
                ax.axvline(v, color="C1", lw=1.4, ls=":", gid="recomputed measurement", label=(
                    f"recomputed {sym}: {_values(again.measurements)}" + (" (= logged)" if same else "")
                    if i == 0 else None))
        ax.axvline(m.threshold, color="k", lw=0.8, ls=":", label=f"threshold {sym} = {m.threshold:g}")
        ax.set_xlabel(f"{table.property_name} ({sym})")
        ax.set_ylabel("density")
        ax.legend(fontsize=8, loc="best")
        title = (f"region {m.region_id}, {touches(len(m.measurements))}: E[{sym}] = {post.mean():.3f}, "
                 f"sd {post.std():.3f}, P({sym} < {m.threshold:g}) = {m.prob_below:.2f}")
        if re_post is not None:
            title += (f"\nrecomputed (--set): E[{sym}] = {re_post.mean():.3f}, sd {re_post.std():.3f}, "
                      f"P({sym} < {again.threshold:g}) = {again.prob_below:.2f}")
        elif isinstance(again, str):
            title += f"\nrecomputed (--set): {again}"
        ax.set_title(title, fontsize=9)
        idx = np.arange(table.k)
        w = 0.27 if re_post is not None else 0.4
        bx.bar(idx - w / 2 * (2 if re_post is not None else 1), prior.class_probs(), w, label="prior (vision)",
               color="0.6")
        bx.bar(idx + (0 if re_post is not None else w / 2), post.class_probs(), w, label="posterior", color="C0")
        if re_post is not None:
            bx.bar(idx + w, re_post.class_probs(), w, label="recomputed posterior", color="C1")
        bx.set_xticks(idx, table.names, rotation=45, ha="right", fontsize=8)
        bx.set_ylim(0, 1)
        bx.set_ylabel("class probability")
        bx.legend(fontsize=8)
        fig.tight_layout()
        yield f"belief_{n}_{m.region_id or 'region'}.png", fig


def plot_beliefs(reader: Any, overrides: Mapping[str, str], out_dir: Path) -> list[Path]:
    """PNG per logged answer (``belief_<n>_<region>.png``): the figures of :func:`belief_figures`."""
    return [save_figure(fig, out_dir / name) for name, fig in belief_figures(reader, overrides)]


def check_overrides(reader: Any, overrides: Mapping[str, str]) -> None:
    """OverrideError for a bad ``estimator.*`` override (before replay recomputes anything)."""
    meta = reader.metadata()
    if reader.has_topic(BELIEF_TOPIC) and "material_table" in meta:
        settings(meta, overrides)


RECOMPUTER = Recomputer("estimator_belief", recompute_beliefs, ("estimator.",), plot_beliefs, check_overrides)
