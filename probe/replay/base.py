"""The parts every replay recomputer shares: :class:`Comparison`, :class:`Recomputer`, overrides, the report.

A *recomputer* is ``fn(reader, overrides) -> list[Comparison]``: it reads the raw
streams and the logged configuration from ``reader`` (a :class:`logs.reader.LogReader`),
applies the ``--set`` overrides it understands, recomputes with the same pure functions
the live path calls, and compares with what the live session logged. The list of
recomputers that ``feelit replay`` runs is :data:`probe.replay.run.RECOMPUTERS` (imported
objects, no names to resolve). Overrides are ``section.key`` strings; a recomputer claims the
sections it reads (``prefixes``); an override no recomputer claims is an :class:`OverrideError`.
A comparison is ``overridden`` when an override changed its inputs; ``--check`` fails only on
differences that are *not* overridden (live and replay must agree to the bit, because they
call the same functions).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

__all__ = ["OverrideError", "Comparison", "Recomputer", "ReplayReport", "parse_overrides", "section",
           "save_figure", "gapped", "format_table", "format_summary", "comparisons_json"]

class OverrideError(ValueError):
    """A ``--set`` override is malformed or out of range (the CLI exits 2); raise it from recomputers."""


@dataclass(frozen=True)
class Comparison:
    """One derived result: what the session logged and what replay recomputed.

    ``logged``/``recomputed`` are short printable summaries (numbers or strings;
    None when there is nothing on that side); ``equal`` is the exact verdict;
    ``detail`` says how it was compared (e.g. max |difference|).
    """

    name: str
    logged: Any
    recomputed: Any
    equal: bool
    detail: str = ""
    overridden: bool = False


#: ``fn(reader, overrides) -> list[Comparison]``
RecomputeFn = Callable[[Any, Mapping[str, str]], list[Comparison]]
#: ``plot(reader, overrides, out_dir) -> list of PNG paths`` (matplotlib, Agg backend already selected)
PlotFn = Callable[[Any, Mapping[str, str], Path], list[Path]]
#: ``check(reader, overrides) -> None``: raise OverrideError for a bad override, cheaply (no recomputing)
CheckFn = Callable[[Any, Mapping[str, str]], None]


@dataclass(frozen=True)
class Recomputer:
    name: str
    fn: RecomputeFn
    #: override sections this recomputer reads, e.g. ("filter.",)
    prefixes: tuple[str, ...] = ()
    plot: PlotFn | None = None
    #: validates the overrides before any recomputer decodes or recomputes anything, so a bad
    #: ``--set`` fails at once (``fn`` must still reject them: ``check`` is optional)
    check: CheckFn | None = None


@dataclass
class ReplayReport:
    comparisons: list[Comparison] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)

    @property
    def mismatches(self) -> list[Comparison]:
        """Differences that count for ``--check`` (not caused by an override)."""
        return [c for c in self.comparisons if not c.equal and not c.overridden]


def parse_overrides(items: Sequence[str]) -> dict[str, str]:
    """``["filter.cutoff_hz=5", ...]`` -> ``{"filter.cutoff_hz": "5"}`` (ValueError on bad syntax)."""
    out: dict[str, str] = {}
    for it in items:
        key, sep, value = it.partition("=")
        key = key.strip()
        if not sep or not key or "." not in key:
            raise OverrideError(f"--set takes section.key=value, got {it!r}")
        out[key] = value.strip()
    return out


def section(overrides: Mapping[str, str], prefix: str) -> dict[str, str]:
    return {k[len(prefix):]: v for k, v in overrides.items() if k.startswith(prefix)}


def save_figure(fig: Any, path: Path) -> Path:
    """Lay out, write (100 dpi) and close one replay plot; returns ``path``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def gapped(t_s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` with a NaN after every gap longer than 5 median sample periods, so that a plotted
    line breaks where the stream had no samples instead of joining them with a straight segment."""
    if len(t_s) < 3:
        return t_s, y
    dt = np.diff(t_s)
    gaps = np.flatnonzero(dt > 5 * float(np.median(dt))) + 1
    if not len(gaps):
        return t_s, y
    return np.insert(t_s.astype(np.float64), gaps, np.nan), np.insert(y.astype(np.float64), gaps, np.nan)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: max(0, width - 3)] + "..."


def format_summary(rep: ReplayReport, width: int = 100) -> str:
    """The report in at most ``width`` columns: one line per result (name, verdict, the logged value,
    and the recomputed one where it differs); :func:`format_table` has every detail."""
    name_w = min(34, max([len("result")] + [len(c.name) for c in rep.comparisons]))
    lines = [f"{'result':<{name_w}}  {'equal':<10}  logged (-> recomputed where it differs)",
             f"{'-' * name_w}  {'-' * 10}  {'-' * 38}"]
    for c in rep.comparisons:
        verdict = "yes" if c.equal else ("overridden" if c.overridden else "NO")
        what = _fmt(c.logged) if c.equal else f"{_fmt(c.logged)} -> {_fmt(c.recomputed)}"
        lines.append(_clip(f"{_clip(c.name, name_w):<{name_w}}  {verdict:<10}  {what}", width))
    return "\n".join(lines)


def comparisons_json(rep: ReplayReport) -> list[dict[str, Any]]:
    """The report as JSON-ready rows (``feelit replay --json``)."""
    return [{"name": c.name, "logged": _fmt(c.logged), "recomputed": _fmt(c.recomputed), "equal": c.equal,
             "overridden": c.overridden, "detail": c.detail} for c in rep.comparisons]


def format_table(rep: ReplayReport) -> str:
    """Every column, the details included (``feelit -v replay``)."""
    rows = [("result", "logged", "recomputed", "equal", "detail")]
    for c in rep.comparisons:
        verdict = "yes" if c.equal else ("overridden" if c.overridden else "NO")
        rows.append((c.name, _fmt(c.logged), _fmt(c.recomputed), verdict, c.detail))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = []
    for r in rows:
        lines.append("  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4])
    lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 6)
    return "\n".join(lines)
