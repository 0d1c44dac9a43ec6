"""``feelit replay FILE [--set key=value ...] [--check] [--out DIR]`` (see :mod:`probe.replay.run`).

Exit codes: 0 done (and, with ``--check``, everything equal), 1 ``--check`` found a
difference that no override explains, 2 unusable input (not an MCAP file,
nothing readable, bad ``--set``).
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

__all__ = ["register"]

#: show a progress bar on stderr for files larger than this
PROGRESS_MIN_BYTES = 8 << 20


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay", help="recompute derived results from a session log and compare",
        description="Recompute every derived result (filtered wrench, and whatever recomputers are registered) "
                    "from the raw logged streams with the logged configuration or overrides, and print a table "
                    "of logged vs recomputed results.")
    p.add_argument("file", help="session log (.mcap, or an unfinished .mcap.part)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a logged setting, e.g. --set filter.cutoff_hz=5 (repeatable)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if a recomputed result differs from the logged one (differences caused by "
                        "--set overrides do not count)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="write PNG figures into DIR: probe_<id>_traces.png (Fn, Ft and mu over each probe, its "
                        "phases, mu_s and mu_k marked), belief_<n>_<region>.png (prior and posterior of each logged "
                        "answer; with --set the recomputed ones beside them) and filter_<topic>.png (raw, logged "
                        "and recomputed filtered wrench)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the comparisons as JSON (every detail)")
    p.set_defaults(func=_cmd_replay)


class _Progress:
    """A progress bar over the file's bytes. Replay reads the file in more than one pass (one
    decode of the streams, then the recomputers' own reads); each pass gets its own bar, so the
    bar never runs backwards."""

    def __init__(self, stream: Any = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.last = 0.0
        self.shown = False
        self.prev_done = -1
        self.pass_no = 1

    def __call__(self, done: int, total: int) -> None:
        if done < self.prev_done:  # a new pass over the file
            self.pass_no += 1
            self.last = 0.0
        self.prev_done = done
        now = time.monotonic()
        if now - self.last < 0.1 and done < total:
            return
        self.last = now
        frac = min(1.0, done / total) if total else 1.0
        bar = "#" * int(frac * 30)
        self.stream.write(f"\rreplay pass {self.pass_no} [{bar:<30}] {frac * 100:5.1f}%")
        self.stream.flush()
        self.shown = True

    def end(self, total: int) -> None:
        if self.shown:
            self.last = 0.0
            self(total, total)
            self.stream.write("\n")
            self.stream.flush()


def _cmd_replay(args: argparse.Namespace) -> int:
    from logs.reader import LogFormatError, open_log
    from .base import comparisons_json, format_summary, format_table, parse_overrides
    from .run import run_replay

    overrides = parse_overrides(args.overrides)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            reader = open_log(args.file)
        except (ValueError, OSError):
            raise
        except Exception as e:  # one line, exit 2, never a traceback
            raise LogFormatError(f"{args.file}: unreadable ({type(e).__name__}: {e})") from e
    n_problems = len(reader.problems)
    for p in reader.problems:
        print(f"feelit replay: warning: {p}", file=sys.stderr)
    if not reader.channels:
        raise LogFormatError(f"{args.file}: no readable messages")
    prog = None
    if not args.no_progress and reader.size >= PROGRESS_MIN_BYTES:
        prog = _Progress()
        reader.progress = prog
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rep = run_replay(reader, overrides, args.out)
    except (ValueError, OSError):
        raise
    except Exception as e:  # a damaged file that got past the reader's checks: one line, exit 2
        raise LogFormatError(f"{args.file}: unreadable ({type(e).__name__}: {e})") from e
    finally:
        if prog is not None:
            prog.end(reader.size)
    for p in reader.problems[n_problems:] + rep.problems:  # found while decoding
        print(f"feelit replay: warning: {p}", file=sys.stderr)
    if not rep.comparisons and "feelit.session" not in reader.metadata():
        raise LogFormatError(f"{args.file}: not a feelit session log (no feelit.session metadata); nothing to replay")
    if args.json:
        import json

        print(json.dumps({"comparisons": comparisons_json(rep), "plots": [str(p) for p in rep.plots]}, indent=1))
    elif rep.comparisons:
        print(format_table(rep) if getattr(args, "verbose", 0) else format_summary(rep))
    else:
        print("nothing to recompute: the log holds no derived results the registered recomputers know")
    for p in rep.plots:
        print(f"wrote {p}")
    if args.check:
        bad = rep.mismatches
        if bad:
            print(f"check FAILED: {len(bad)} result(s) differ from the log: {', '.join(c.name for c in bad)}",
                  file=sys.stderr)
            return 1
        print("check passed" + (" (overridden results not counted)" if overrides else ""))
    return 0
