"""Replay recomputer for the live filtered wrench (``/ft/wrench_filtered``): the same
:func:`probe.filtering.filter_wrench` over the raw ``/ft/wrench`` samples, matched by sequence number.

Overrides: ``filter.*`` (e.g. ``--set filter.cutoff_hz=5``).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from probe import filtering

from .base import Comparison, OverrideError, Recomputer, gapped, save_figure, section

__all__ = ["RECOMPUTER", "recompute_filtered_wrench", "plot_filtered_wrench"]

log = logging.getLogger(__name__)

_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")


def _filter_jobs(reader: Any, overrides: Mapping[str, str]) -> list[tuple[str, filtering.WrenchFilterConfig | None,
                                                                            filtering.WrenchFilterConfig, bool]]:
    """(filtered topic, logged config or None, config to use, overridden) for every filtered stream."""
    sets = section(overrides, "filter.")
    jobs = []
    for name, d in reader.metadata().items():
        if not name.startswith(filtering.METADATA_PREFIX):
            continue
        topic = name[len(filtering.METADATA_PREFIX):]
        try:
            logged = filtering.config_from_metadata(d)
        except ValueError as e:
            log.warning("%s: %s; not recomputed", topic, e)
            continue
        try:
            use = logged.with_overrides(sets) if sets else logged
        except ValueError as e:
            raise OverrideError(f"--set filter.*: {e}") from None
        jobs.append((topic, logged, use, use != logged))
    if not jobs and sets:
        # nothing was filtered live: filter the raw stream with defaults + overrides (no logged side)
        try:
            cfg = filtering.WrenchFilterConfig().with_overrides(sets)
        except ValueError as e:
            raise OverrideError(f"--set filter.*: {e}") from None
        if reader.has_topic(cfg.source_topic):
            jobs.append(("/ft/wrench_filtered", None, cfg, True))
    return jobs


def _recompute_one(reader: Any, cfg: filtering.WrenchFilterConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    raw = reader.wrench_arrays(cfg.source_topic)
    # the live filter saw the samples in driver order
    s = raw["seq"]
    if len(s) > 1 and not bool(np.all(s[1:] > s[:-1])):
        order = np.argsort(s, kind="stable")
        raw = {k: v[order] for k, v in raw.items()}
    return raw, filtering.filter_wrench(cfg, raw["wrench"])


def _take(d: dict[str, np.ndarray], sel: Any) -> dict[str, np.ndarray]:
    return {k: v[sel] for k, v in d.items()}


def recompute_filtered_wrench(reader: Any, overrides: Mapping[str, str]) -> list[Comparison]:
    """Re-filter the raw F/T stream(s) with the logged (or overridden) filter and compare."""
    out = []
    for topic, logged_cfg, cfg, overridden in _filter_jobs(reader, overrides):
        if not reader.has_topic(cfg.source_topic):
            log.warning("%s: raw stream %s is not in the file; not recomputed", topic, cfg.source_topic)
            continue
        raw, y = _recompute_one(reader, cfg)
        desc = f"butterworth order {cfg.order}, {cfg.cutoff_hz:g} Hz @ {cfg.sample_rate_hz:g} Hz"
        if logged_cfg is None or not reader.has_topic(topic):
            out.append(Comparison(topic, None, f"{len(y)} samples ({desc})", False,
                                  "no logged filtered stream to compare", overridden=True))
            continue
        lg = reader.wrench_arrays(topic)
        if len(lg["seq"]) > 1 and not bool(np.all(lg["seq"][1:] > lg["seq"][:-1])):
            lg = _take(lg, np.argsort(lg["seq"], kind="stable"))
        if len(lg["seq"]) and len(raw["seq"]) and raw["seq"][0] < lg["seq"][0]:
            # the live filter's first input is the raw sample of the first filtered one
            raw = _take(raw, raw["seq"] >= lg["seq"][0])
            y = filtering.filter_wrench(cfg, raw["wrench"])
        # a filtered sample carries the host time and sequence number of its raw sample (raw is seq-sorted)
        rs, ls = raw["seq"], lg["seq"]
        identity = len(rs) == len(ls) and np.array_equal(rs, ls)
        if identity:
            idx = np.arange(len(ls))
            matched = raw["host_ns"] == lg["host_ns"]
        elif len(rs):
            idx = np.clip(np.searchsorted(rs, ls), 0, len(rs) - 1)
            matched = (rs[idx] == ls) & (raw["host_ns"][idx] == lg["host_ns"])
        else:
            idx, matched = np.zeros(len(ls), np.int64), np.zeros(len(ls), bool)
        lv = lg["wrench"]
        n_match = int(np.count_nonzero(matched))
        unmatched = len(ls) - n_match
        all_matched = unmatched == 0
        if n_match:
            if identity and all_matched:
                a, b = lv, y
            else:
                a, b = lv[matched], y[idx[matched]]
            same = np.array_equal(np.ascontiguousarray(a).view(np.int64), np.ascontiguousarray(b).view(np.int64))
            maxdiff = 0.0 if same else float(np.nanmax(np.abs(a - b)))
        else:
            maxdiff, same = float("nan"), False
        gaps = int(np.count_nonzero(np.diff(rs) != 1)) if len(rs) > 1 else 0
        equal = same and unmatched == 0 and n_match > 0
        notes = [f"{n_match} samples compared", "bit-exact" if same and n_match else f"max |diff| {maxdiff:.3g}"]
        if unmatched:
            notes.append(f"{unmatched} logged filtered samples have no raw sample")
        if len(rs) and len(ls) and rs[0] != ls[0]:
            notes.append(f"raw samples from seq {ls[0]} to {rs[0] - 1} are missing")
        if gaps:
            notes.append(f"raw stream has {gaps} sequence gap(s)")
        if getattr(reader, "bad_chunks", 0):
            notes.append(f"{reader.bad_chunks} corrupt chunk(s) skipped")
        rms_l = float(np.sqrt(np.mean(lv[:, 2] ** 2))) if len(lv) else float("nan")
        rms_r = float(np.sqrt(np.mean(y[idx[matched], 2] ** 2))) if n_match else float("nan")
        out.append(Comparison(topic, f"{len(ls)} samples, rms Fz {rms_l:.4f} N",
                              f"{len(y)} samples, rms Fz {rms_r:.4f} N ({desc})", equal, "; ".join(notes),
                              overridden))
    return out


def plot_filtered_wrench(reader: Any, overrides: Mapping[str, str], out_dir: Path) -> list[Path]:
    """PNG per filtered stream: raw, logged filtered and recomputed Fx/Fy/Fz over time (lines break at
    gaps in the stream)."""
    import matplotlib.pyplot as plt

    paths = []
    for topic, logged_cfg, cfg, _ov in _filter_jobs(reader, overrides):
        if not reader.has_topic(cfg.source_topic):
            continue
        raw, y = _recompute_one(reader, cfg)
        if not len(raw["seq"]):
            continue
        t0 = raw["host_ns"][0]
        step = max(1, len(raw["seq"]) // 20000)  # keep the PNG light
        t = (raw["host_ns"][::step] - t0) * 1e-9
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(11, 7))
        lg = reader.wrench(topic) if logged_cfg is not None and reader.has_topic(topic) else None
        for i, ax in enumerate(axes):
            k = _AXES[i]
            ax.plot(*gapped(t, raw["wrench"][::step, i]), color="0.75", lw=0.6, label=f"raw {cfg.source_topic}")
            if lg is not None and len(lg):
                # wide and light under the recomputed line: both stay visible where they agree
                ax.plot(*gapped((lg["host_ns"][::step] - t0) * 1e-9, lg[k][::step]), lw=2.4, color="C0", alpha=0.55,
                        label=f"logged {topic} (live)")
            ax.plot(*gapped(t, y[::step, i]), lw=0.8, ls="--", color="C1", label="recomputed by replay")
            ax.set_ylabel(f"{k} [N]")
        axes[0].set_title(f"{topic}: {cfg.cutoff_hz:g} Hz Butterworth low-pass, order {cfg.order}, of "
                          f"{cfg.source_topic} (sensor frame, bias and tool weight included)", fontsize=10)
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
        axes[-1].set_xlabel("time since first sample [s]")
        paths.append(save_figure(fig, out_dir / f"filter_{topic.strip('/').replace('/', '_')}.png"))
    return paths



RECOMPUTER = Recomputer("wrench_filter", recompute_filtered_wrench, ("filter.",), plot_filtered_wrench)
