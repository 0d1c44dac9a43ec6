"""Replay recomputer for probe results: the same :func:`probe.friction.extract_friction` on the logged streams.

For every probe that finished (metadata ``feelit.probe.<id>`` with its windows),
exactly the wrench and arm samples the live extraction used are read back from the log
(:func:`probe.record.probe_data_from_log`: the probe's window and the sequence numbers its
record names), run through
:func:`extract_friction` with the logged config and target, and compared field by
field, bit for bit, with the logged ``/probe/result``.

A second recomputer, :data:`FRICTION_RECOMPUTER`, compares the per-sample
friction trace each probe logged on ``/probe/friction`` (``FrictionSample``: Fn, Ft
[N], mu, slip speed [m/s] and phase of every sample of the drag, stamped with the
host time of its wrench sample) with the trace of the recomputed
:class:`FrictionResult`: same count, same stamps, values bit for bit.  The logged
samples are decoded straight from their CDR bytes into numpy arrays
(:func:`probe.record.friction_sample_arrays`), not message by message.

Overrides: ``--set probe.<section>.<key>=<value>`` changes the probe config
(e.g. ``probe.filter.cutoff_hz=5``, ``probe.extraction.measurement=kinetic``);
the comparisons are then marked overridden.
"""
from __future__ import annotations

import math
import textwrap
import weakref
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from probe.config import ProbeConfig
from probe.friction import _LOADED_FRACTION, FrictionResult, Phase, extract_friction
from probe.record import (FRICTION_TOPIC, METADATA_PREFIX, decoded, RESULT_TOPIC, friction_sample_arrays, friction_samples,
                          WRENCH_TOPIC, logged_probe_ids, probe_data_from_log, read_probe_record, result_message)

from .base import Comparison, OverrideError, Recomputer, gapped, save_figure, section

__all__ = ["RESULT_RECOMPUTER", "FRICTION_RECOMPUTER", "TRACES", "ProbeTrace", "probe_traces", "probe_trace_figure",
           "recompute_probe_results",
           "recompute_friction_samples", "friction_from_log", "cached_friction", "compare_friction_samples",
           "plot_probe_traces"]

#: ProbeResult message fields compared (all but the stamp, which is when the result was computed)
_FIELDS = ("probe_id", "region_id", "contact_point_m", "mu_static", "mu_static_sd", "mu_kinetic", "mu_kinetic_sd",
           "n_samples", "normal_force_n", "slide_speed_m_s", "quality_flags", "quality_reasons", "accepted",
           "measurement_kind", "measurement_value", "measurement_sd", "n_stick", "n_kinetic", "mu_kinetic_se")
#: FrictionSample float fields compared
_SAMPLE_FLOATS = ("normal_force_n", "tangential_force_n", "mu", "slip_speed_m_s")


def friction_from_log(reader: Any, probe_id: int, overrides: Mapping[str, Any] | None = None) -> FrictionResult:
    """Recompute one probe's :class:`FrictionResult` from a log (``overrides``: dotted probe-config keys):
    the logged record, exactly the samples it names, the same :func:`extract_friction`."""
    rec = read_probe_record(reader, probe_id)
    cfg = rec.config.with_overrides(overrides) if overrides else rec.config
    return extract_friction(probe_data_from_log(reader, rec), cfg, rec.target, force=rec.force)


#: reader -> {(probe id, overrides): FrictionResult}: the probe, friction and belief recomputers of one
#: replay share one extraction per probe (the file does not change while a reader is open)
_FRICTION_CACHE: "weakref.WeakKeyDictionary[Any, dict[tuple[Any, ...], FrictionResult]]" = weakref.WeakKeyDictionary()


def cached_friction(reader: Any, probe_id: int, overrides: Mapping[str, Any] | None = None) -> FrictionResult:
    """:func:`friction_from_log`, computed once per reader, probe and overrides."""
    key = (int(probe_id), tuple(sorted((k, repr(v)) for k, v in (overrides or {}).items())))
    try:
        per = _FRICTION_CACHE.setdefault(reader, {})
    except TypeError:  # a reader that cannot be weakly referenced: no cache
        return friction_from_log(reader, probe_id, overrides)
    if key not in per:
        per[key] = friction_from_log(reader, probe_id, overrides or None)
    return per[key]


def _configs(reader: Any, probe_id: int, sets: Mapping[str, str]) -> tuple[ProbeConfig, ProbeConfig]:
    """(logged config, config with the ``probe.*`` overrides) of one probe; OverrideError if they are bad."""
    base = read_probe_record(reader, probe_id).config
    try:
        cfg = base.with_overrides(sets) if sets else base
        if sets:
            cfg.validate()
    except ValueError as e:
        raise OverrideError(f"--set probe.*: {e}") from None
    return base, cfg


# ----------------------------------------------------------------------------- friction samples

def _bits_equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Elementwise: the same float64 bits, or both NaN."""
    return (a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| (0 where both are NaN, inf where only one is); 0 for empty arrays."""
    if not len(a):
        return 0.0
    d = np.abs(a - b)
    d[np.isnan(a) & np.isnan(b)] = 0.0
    d[np.isnan(a) != np.isnan(b)] = np.inf
    return float(d.max())


_UNITS = {"normal_force_n": ("Fn", " N"), "tangential_force_n": ("Ft", " N"), "mu": ("mu", ""),
          "slip_speed_m_s": ("speed", " m/s")}


def compare_friction_samples(logged: Mapping[str, np.ndarray], f: FrictionResult) -> tuple[bool, str]:
    """One probe's logged samples (arrays as from :func:`friction_sample_arrays`, one probe) against the
    samples the probe record writes for ``f`` (:func:`probe.record.friction_samples`) (every sample whose phase is not OUTSIDE).
    Returns (bit-equal, one-line detail)."""
    rec = friction_samples(f)
    ls, rs = logged["stamp_ns"], rec["stamp_ns"]
    if len(ls) == len(rs) and np.array_equal(ls, rs):
        li = ri = slice(None)
        only_l = only_r = 0
    else:
        _, li, ri = np.intersect1d(ls, rs, return_indices=True)
        only_l, only_r = len(ls) - len(li), len(rs) - len(ri)
    n_cmp = len(rs) if isinstance(ri, slice) else len(ri)
    same_vals = all(bool(_bits_equal(logged[k][li], rec[k][ri]).all()) for k in _SAMPLE_FLOATS)
    phase_diff = int(np.count_nonzero(logged["phase"][li] != rec["phase"][ri]))
    equal = only_l == 0 and only_r == 0 and same_vals and phase_diff == 0
    if equal:
        return True, f"{n_cmp} samples: stamps, Fn, Ft, mu, speed, phase bit-equal"
    notes = []
    if len(ls) != len(rs):
        notes.append(f"{len(ls)} logged vs {len(rs)} recomputed samples")
    if only_l or only_r:
        notes.append(f"stamps: {only_l} only logged, {only_r} only recomputed")
    notes.append(f"{n_cmp} at common stamps: max |diff| " + ", ".join(
        f"{_UNITS[k][0]} {_max_abs_diff(logged[k][li], rec[k][ri]):.3g}{_UNITS[k][1]}" for k in _SAMPLE_FLOATS))
    if phase_diff:
        notes.append(f"{phase_diff} phase label(s) differ")
    return False, "; ".join(notes)


def recompute_friction_samples(reader: Any, overrides: Mapping[str, str]) -> list[Comparison]:
    """Per probe: the logged ``/probe/friction`` trace against the one of the recomputed FrictionResult."""
    sets = section(overrides, "probe.")
    pids = logged_probe_ids(reader)
    if not pids and not reader.has_topic(FRICTION_TOPIC):
        return []
    logged = friction_sample_arrays(reader)
    order = np.lexsort((logged["stamp_ns"], logged["probe_id"]))  # by probe, then stamp (stable)
    logged = {k: v[order] for k, v in logged.items()}
    ids, first, counts = np.unique(logged["probe_id"], return_index=True, return_counts=True)
    bounds = {int(p): (int(a), int(c)) for p, a, c in zip(ids, first, counts)}  # probe -> (first row, count)
    out: list[Comparison] = []
    for pid in pids:
        base, cfg = _configs(reader, pid, sets)
        f = cached_friction(reader, pid, sets or None)
        a, n = bounds.get(pid, (0, 0))
        mine = {k: v[a:a + n] for k, v in logged.items()}
        equal, detail = compare_friction_samples(mine, f)
        n_rec = int(np.count_nonzero(f.phase != Phase.OUTSIDE))
        out.append(Comparison(f"probe {pid} friction samples", f"{n} drag samples" if n else None,
                              f"{n_rec} drag samples", equal, detail, overridden=cfg != base))
    for pid in sorted(set(bounds) - set(pids)):
        out.append(Comparison(f"probe {pid} friction samples", f"{bounds[pid][1]} drag samples", None, False,
                              f"no probe record ({METADATA_PREFIX}{pid} metadata with its windows) to recompute from"))
    return out


def _same(x: Any, y: Any) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        return x == y or (math.isnan(x) and math.isnan(y))
    if isinstance(x, tuple) and isinstance(y, tuple):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    return bool(x == y)


def _summary(msg: Any) -> str:
    return (f"mu_s {msg.mu_static:.6g} mu_k {msg.mu_kinetic:.6g} flags {msg.quality_flags} "
            f"{'accepted' if msg.accepted else 'withheld'}")


def recompute_probe_results(reader: Any, overrides: Mapping[str, str]) -> list[Comparison]:
    sets = section(overrides, "probe.")
    logged: dict[int, Any] = {}
    for m in decoded(reader, RESULT_TOPIC):
        logged[int(m.msg.probe_id)] = m.msg
    out: list[Comparison] = []
    for pid in logged_probe_ids(reader):
        base, cfg = _configs(reader, pid, sets)
        f = cached_friction(reader, pid, sets or None)
        rec = result_message(pid, read_probe_record(reader, pid).target, f, 0)
        lg = logged.get(pid)
        if lg is None:
            out.append(Comparison(f"probe {pid} result", None, _summary(rec), False, "no /probe/result logged",
                                  overridden=cfg != base))
            continue
        diff = [k for k in _FIELDS if not _same(getattr(lg, k), getattr(rec, k))]
        out.append(Comparison(f"probe {pid} result", _summary(lg), _summary(rec), not diff,
                              f"{len(_FIELDS)} fields bit-equal" if not diff else "differs: " + ", ".join(diff),
                              overridden=cfg != base))
    return out


def check_overrides(reader: Any, overrides: Mapping[str, str]) -> None:
    """OverrideError for a bad ``probe.*`` override (before replay recomputes anything)."""
    sets = section(overrides, "probe.")
    for pid in logged_probe_ids(reader):
        _configs(reader, pid, sets)


_PHASE_COLORS = {"approach": "#dddddd", "tare": "#cfe8ff", "contact": "#ffe4b5", "preload": "#ffd0d0",
                 "slide": "#d8f5d0", "unload": "#f0d8ff", "retract": "#eeeeee"}


def _probe_phases(reader: Any, topic: str) -> dict[int, list[tuple[str, int, int]]]:
    """probe id -> [(phase, enter ns, exit ns)] from logged ProbeEvent records (enter/exit pairs)."""
    open_: dict[tuple[int, str], int] = {}
    out: dict[int, list[tuple[str, int, int]]] = {}
    for m in reader.messages(topic):
        e = m.msg
        if not hasattr(e, "phase"):
            continue
        key = (e.probe_id, e.phase)
        if e.event == "enter":
            open_[key] = e.stamp_ns
        elif e.event in ("exit", "abort") and key in open_:
            out.setdefault(e.probe_id, []).append((e.phase, open_.pop(key), e.stamp_ns))
    return out


def _abort_details(reader: Any, topic: str) -> dict[int, str]:
    """probe id -> ``"<phase>: <detail>"`` of its logged abort event (the last one)."""
    out: dict[int, str] = {}
    for m in reader.messages(topic):
        e = m.msg
        if getattr(e, "event", None) == "abort":
            out[int(e.probe_id)] = f"{e.phase}: {e.detail}" if e.detail else str(e.phase)
    return out


@dataclass(frozen=True)
class ProbeTrace:
    """What one probe's trace figure draws. Times in host ns; forces N; coefficients dimensionless.

    ``source`` says where the arrays come from: the extraction recomputed over the whole probe
    window (``FrictionResult``: zero-phase filtered Fn and tangential magnitude Ft, mu where Fn is
    at least half the target); for a probe without a complete record (aborted before its motion
    finished), the logged ``/probe/friction`` samples of the drag alone; for a probe that stopped
    before the drag (no friction samples), the raw F/T force over its phases (``raw_force_n``).
    """

    probe_id: int
    t_ns: np.ndarray
    fn_n: np.ndarray
    ft_n: np.ndarray
    mu: np.ndarray
    source: str
    phases: tuple[tuple[str, int, int], ...] = ()
    mu_static: float = math.nan
    mu_static_sd: float = math.nan
    mu_kinetic: float = math.nan
    mu_kinetic_se: float = math.nan
    slip_onset_ns: int = -1
    #: first and last steady-sliding sample (the kinetic window), host ns; None without one
    steady_ns: tuple[int, int] | None = None
    n_kinetic: int = 0
    measurement_kind: str = ""
    target_force_n: float = math.nan
    cutoff_hz: float = math.nan
    verdict: str = ""
    region_id: str = ""
    #: (N, 3) raw force [N] in the sensor frame minus its mean over the probe's first tare (or its
    #: first sample), for a probe that stopped before the drag: no Fn, Ft or mu to draw
    raw_force_n: np.ndarray | None = None


def _trace_from_result(pid: int, f: FrictionResult, cfg: ProbeConfig, phases: tuple[tuple[str, int, int], ...],
                       note: str, region_id: str) -> ProbeTrace:
    steady = np.flatnonzero(f.phase == Phase.STEADY)
    if f.ok:
        verdict = "accepted"
    else:
        verdict = ("withheld: " if f.measurement is None else "forced: ") + "; ".join(f.reasons)
    return ProbeTrace(
        pid, f.t_ns, f.fn_n, f.ft_n, f.mu, f"recomputed from the raw wrench and arm streams{note}", phases,
        f.mu_static, f.mu_static_sd, f.mu_kinetic, f.mu_kinetic_se, f.slip_onset_ns,
        (int(f.t_ns[steady[0]]), int(f.t_ns[steady[-1]])) if len(steady) else None, f.n_kinetic,
        f.measurement_kind, cfg.load.target_force_n, cfg.filter.cutoff_hz, verdict, region_id)


def probe_traces(reader: Any, overrides: Mapping[str, str]) -> list[ProbeTrace]:
    """One :class:`ProbeTrace` per probe of the log: recomputed over the whole probe (with the
    ``probe.*`` overrides) where its record allows, else its logged friction samples; phases from
    every ``ProbeEvent`` topic."""
    sets = section(overrides, "probe.")
    ev_topics = [t for t, i in reader.topics.items() if i.ros_type == "feelit_msgs/msg/ProbeEvent"]
    phases: dict[int, list[tuple[str, int, int]]] = {}
    for t in ev_topics:
        for k, v in _probe_phases(reader, t).items():
            phases.setdefault(k, []).extend(v)

    def ph(pid: int) -> tuple[tuple[str, int, int], ...]:
        return tuple(sorted(phases.get(pid, []), key=lambda x: x[1]))

    out: dict[int, ProbeTrace] = {}
    # probe id -> (why not recomputed, region) for the logged-samples fallback
    fallback: dict[int, tuple[str, str]] = {}
    for pid in logged_probe_ids(reader):
        rec = read_probe_record(reader, pid)
        if not rec.complete:
            fallback[pid] = (f"aborted: {rec.aborted}" if rec.aborted else "", rec.target.region_id)
            continue
        _, cfg = _configs(reader, pid, sets)
        note = "" if not sets else " with --set " + ", ".join(f"probe.{k}={v}" for k, v in sorted(sets.items()))
        try:
            f = cached_friction(reader, pid, sets or None)
        except ValueError as e:  # e.g. damaged streams: the logged samples, and why
            fallback[pid] = (f"not recomputed: {e}", rec.target.region_id)
            continue
        out[pid] = _trace_from_result(pid, f, cfg, ph(pid), note, rec.target.region_id)
    fr_topics = [t for t, i in reader.topics.items() if i.ros_type == "feelit_msgs/msg/FrictionSample"]
    parts = [friction_sample_arrays(reader, t) for t in fr_topics]
    fr = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}
    for pid in (np.unique(fr["probe_id"]).tolist() if fr else []):
        if pid in out:
            continue
        sel = np.flatnonzero(fr["probe_id"] == pid)
        sel = sel[np.argsort(fr["stamp_ns"][sel], kind="stable")]
        why, region = fallback.get(pid, ("", ""))
        out[pid] = ProbeTrace(int(pid), fr["stamp_ns"][sel], fr["normal_force_n"][sel], fr["tangential_force_n"][sel],
                              fr["mu"][sel], "logged friction samples (the drag only)", ph(pid), verdict=why,
                              region_id=region)
    aborts: dict[int, str] = {}
    for t in ev_topics:
        aborts.update(_abort_details(reader, t))
    for pid, spans in phases.items():
        if pid in out or not spans:
            continue
        raw = _raw_trace(reader, int(pid), ph(pid), fallback.get(pid, ("", ""))[1])
        if raw is not None:
            out[pid] = replace(raw, verdict=f"aborted in {aborts[pid]}" if pid in aborts else "stopped")
    return [out[k] for k in sorted(out)]


def _raw_trace(reader: Any, pid: int, phases: tuple[tuple[str, int, int], ...], region_id: str) -> ProbeTrace | None:
    """The raw F/T force over a probe's phases (sensor frame, minus the mean over its first tare, or
    its first sample without one); None without wrench samples there."""
    if not reader.has_topic(WRENCH_TOPIC):
        return None
    w = reader.wrench_arrays(WRENCH_TOPIC, phases[0][1], max(e for _, _, e in phases))
    t = w["host_ns"]
    if not len(t):
        return None
    f = np.asarray(w["wrench"][:, :3], dtype=np.float64)
    tare = [(b, e) for name, b, e in phases if name == "tare"]
    m = (t >= tare[0][0]) & (t <= tare[0][1]) if tare else np.zeros(len(t), bool)
    bias = f[m].mean(axis=0) if m.any() else f[0]
    nan = np.full(len(t), np.nan)
    return ProbeTrace(pid, t, nan, nan, nan, f"raw {WRENCH_TOPIC} force (no friction samples: it stopped before "
                      "the drag)", phases, region_id=region_id, raw_force_n=f - bias)


def _stagger(extents: Sequence[tuple[float, float]], pad: float) -> list[int]:
    """Row per label so that no two labels of a row overlap: ``extents`` are (left, right) in one
    unit (pixels), ``pad`` the least gap; greedy, the lowest free row, in the order given."""
    ends: list[float] = []
    rows = []
    for x0, x1 in extents:
        for r, end in enumerate(ends):
            if x0 >= end + pad:
                ends[r] = x1
                rows.append(r)
                break
        else:
            ends.append(x1)
            rows.append(len(ends) - 1)
    return rows


def _phase_strip(ax: Any, spans: Sequence[tuple[str, float, float]]) -> list[Any]:
    """Coloured phase spans (``(name, start s, end s)``) on the strip axes ``ax`` with their names,
    staggered in rows so that no two names overlap (measured with the figure's renderer: lay the
    figure out first) and kept inside the axes. Returns the name texts."""
    fig = ax.figure
    texts = []
    for name, b, e in spans:
        ax.axvspan(b, e, color=_PHASE_COLORS.get(name, "#f5f5f5"), lw=0)
        texts.append(ax.text((b + e) / 2, 0.5, name, ha="center", va="center", fontsize=8, clip_on=False,
                             gid="phase"))
    if not texts:
        return texts
    renderer = fig.canvas.get_renderer()
    box = ax.get_window_extent(renderer)
    inv = ax.transData.inverted()
    ext = []
    for tx in texts:
        bb = tx.get_window_extent(renderer)
        shift = max(0.0, box.x0 + 2 - bb.x0) - max(0.0, bb.x1 - (box.x1 - 2))  # keep it inside the axes
        if shift:
            x_px = ax.transData.transform((tx.get_position()[0], 0))[0] + shift
            tx.set_x(float(inv.transform((x_px, 0))[0]))
        ext.append((bb.x0 + shift, bb.x1 + shift))
    order = sorted(range(len(texts)), key=lambda i: ext[i][0])
    rows_sorted = _stagger([ext[i] for i in order], pad=6.0)
    rows = [0] * len(texts)
    for i, r in zip(order, rows_sorted):
        rows[i] = r
    n_rows = max(rows) + 1
    ax.set_ylim(0, n_rows)
    for tx, r in zip(texts, rows):
        tx.set_y(n_rows - r - 0.5)
    return texts


def _pm(v: float, sd: float) -> str:
    """``v +- sd`` with the sd to two significant digits and ``v`` to the same decimals (at least 3)."""
    if not math.isfinite(sd) or sd <= 0:
        return f"{v:.3f}"
    dec = max(3, 1 - math.floor(math.log10(sd)))
    return f"{v:.{dec}f} \u00b1 {sd:.{dec}f}"


def probe_trace_figure(tr: ProbeTrace) -> Any:
    """The figure of one probe: a phase strip, Fn and Ft over the whole probe, and mu with mu_s
    (at the slip onset) and mu_k (over the steady-sliding window) marked. Laid out; the caller
    saves or closes it (:func:`probe.replay.base.save_figure`)."""
    import matplotlib.pyplot as plt

    ends = ([int(tr.t_ns[0]), int(tr.t_ns[-1])] if len(tr.t_ns) else []) + [v for p in tr.phases for v in p[1:]]
    if not ends:
        raise ValueError(f"probe {tr.probe_id}: no samples and no phases to plot")
    t0, t1 = min(ends), max(ends)

    def s(ns: Any) -> Any:  # host ns -> s since the probe's start (int64 difference first: no rounding)
        return (np.asarray(ns, dtype=np.int64) - t0) * 1e-9

    t = s(tr.t_ns)
    fig, (sx, a1, a2) = plt.subplots(3, 1, sharex=True, figsize=(11, 6.4),
                                     gridspec_kw={"height_ratios": [0.5, 3, 2.2]})
    spans = [(name, float(s(b)), float(s(e))) for name, b, e in tr.phases]
    for name, b, e in spans:
        for ax in (a1, a2):
            ax.axvspan(b, e, color=_PHASE_COLORS.get(name, "#f5f5f5"), alpha=0.45, lw=0)
    filt = f", {tr.cutoff_hz:g} Hz low-pass" if math.isfinite(tr.cutoff_hz) else ""
    if tr.raw_force_n is not None:
        bias = "its first tare" if any(name == "tare" for name, _, _ in tr.phases) else "its first sample"
        for k, name in enumerate(("fx", "fy", "fz")):
            a1.plot(*gapped(t, tr.raw_force_n[:, k]), lw=1.0, color=f"C{k + 4}", gid=name,
                    label=f"{name} (sensor frame, minus {bias})" if k == 0 else name)
        a2.text(0.5, 0.5, "no mu: the probe stopped before the drag", transform=a2.transAxes, ha="center",
                va="center", fontsize=9, color="0.3")
        a2.set_yticks([])
    else:
        a1.plot(t, tr.fn_n, lw=1.1, color="C0", gid="Fn", label=f"Fn (normal{filt})")
        a1.plot(t, tr.ft_n, lw=1.1, color="C1", gid="Ft", label="Ft (tangential magnitude)")
    a1.axhline(0.0, color="0.6", lw=0.6)  # the zero of force, always in view
    has_target = math.isfinite(tr.target_force_n)
    if has_target:
        a1.axhline(tr.target_force_n, color="0.35", lw=0.8, ls=":", label=f"target Fn {tr.target_force_n:g} N")
    if tr.raw_force_n is None:
        a2.plot(t, tr.mu, lw=1.0, color="k", gid="mu",
                label=f"mu = Ft / Fn (Fn \u2265 {_LOADED_FRACTION * tr.target_force_n:g} N)" if has_target
                else "mu = Ft / Fn")
    if tr.slip_onset_ns >= 0:
        ts = float(s(tr.slip_onset_ns))
        for ax in (a1, a2):
            ax.axvline(ts, color="C3", lw=0.9, ls="--", gid="slip onset", label="slip onset" if ax is a1 else None)
        if math.isfinite(tr.mu_static):
            a2.plot([ts], [tr.mu_static], marker="v", ms=9, color="C3", ls="none", gid="mu_s",
                    label=f"mu_s = {_pm(tr.mu_static, tr.mu_static_sd)} (peak at slip)"
                          + ("\n= the measurement" if tr.measurement_kind == "static" else ""))
    if tr.steady_ns is not None and math.isfinite(tr.mu_kinetic):
        k0, k1 = (float(v) for v in s(tr.steady_ns))
        a2.plot([k0, k1], [tr.mu_kinetic] * 2, color="C2", lw=3, solid_capstyle="butt", gid="mu_k",
                label=f"mu_k = {_pm(tr.mu_kinetic, tr.mu_kinetic_se)} (se) over\nsteady sliding ({tr.n_kinetic} samples)"
                      + ("\n= the measurement" if tr.measurement_kind == "kinetic" else ""))
    finite = tr.mu[np.isfinite(tr.mu)]
    marks = [v for v in (tr.mu_static, tr.mu_kinetic) if math.isfinite(v)]
    # scaled to the coefficients where there are any (Ft / Fn spikes while Fn falls at unload are
    # no friction), else to the 99.5th percentile of the trace
    if marks:
        top = 1.5 * max(marks)
    else:
        top = 1.25 * max([0.1] + ([float(np.percentile(finite, 99.5))] if len(finite) else []))
    a2.set_ylim(min(0.0, float(finite.min()) if len(finite) else 0.0), top)
    a1.set_ylabel("force [N]")
    a2.set_ylabel("mu")
    a2.set_xlabel("time since probe start [s]")
    for ax in (a1, a2):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    sx.set_xlim(0.0, max(float(s(t1)), 1e-3))
    sx.set_yticks([])
    sx.tick_params(axis="x", length=0)
    for side in ("top", "right", "left"):
        sx.spines[side].set_visible(False)
    title = (f"probe {tr.probe_id}" + (f", region {tr.region_id}" if tr.region_id else "")
             + (f" ({tr.verdict})" if tr.verdict else "") + f": {tr.source}")
    lines = textwrap.wrap(title, 150)  # the figure's width at 9 pt; at most three lines
    sx.set_title("\n".join(lines[:3]) + (" ..." if len(lines) > 3 else ""), fontsize=9, loc="left")
    fig.tight_layout()
    _phase_strip(sx, spans)
    return fig


def plot_probe_traces(reader: Any, overrides: Mapping[str, str], out_dir: Path) -> list[Path]:
    """PNG per probe (``probe_<id>_traces.png``): :func:`probe_trace_figure` of each :func:`probe_traces`."""
    return [save_figure(probe_trace_figure(tr), out_dir / f"probe_{tr.probe_id}_traces.png")
            for tr in probe_traces(reader, overrides)]


def _no_comparisons(reader: Any, overrides: Mapping[str, str]) -> list[Comparison]:
    return []


RESULT_RECOMPUTER = Recomputer("probe_result", recompute_probe_results, ("probe.",), check=check_overrides)
FRICTION_RECOMPUTER = Recomputer("probe_friction", recompute_friction_samples, ("probe.",), check=check_overrides)
#: plots only: per-probe Fn/Ft/mu traces over the whole probe (recomputed with the ``probe.*`` overrides),
#: phases in a strip above, mu_s and mu_k marked
TRACES = Recomputer("probe_traces", _no_comparisons, ("probe.",), plot_probe_traces, check_overrides)
