"""The ``feelit`` console script: a thin dispatcher over explicitly imported command modules.

Each command module has ``register(subparsers)``; a subcommand sets ``func`` (``args -> int``
exit code) on its parser. The modules are imported by name here (no string registry), so a
reader, grep and an import checker can follow every command to its code. A command module
imports its heavy dependencies (open3d, matplotlib, ur_rtde) inside its handler, so
``feelit --help`` stays fast.

Exit codes: 0 success, 1 a check failed (e.g. ``replay --check``), 2 bad input
(usage, unreadable or malformed file, bad value), 3 a device problem
(:class:`drivers.errors.DriverError`), 4 a probe session stopped early after an abort or in which no
target gave a measurement, 130 Ctrl-C (SIGINT), 143 SIGTERM, 129 SIGHUP (128 + the signal number).
"""
from __future__ import annotations

import argparse
import logging
import sys
from typing import NoReturn, Sequence

import estimator.cli
import estimator.map.cli
import estimator.table_cli
import logs.cli
import mock_hw.cli
import probe.replay.cli

from . import calibrate_cmd, check_cmd, demo, look_session, measurements_cmd, plan_cmd, probe_cmd

#: modules whose ``register(subparsers)`` adds subcommands, in help order
COMMAND_MODULES = (estimator.cli, estimator.table_cli, measurements_cmd, calibrate_cmd, estimator.map.cli, look_session,
                   logs.cli, probe.replay.cli, check_cmd, plan_cmd, probe_cmd, mock_hw.cli, demo)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("feelit")
    except Exception:  # not installed (running from a source tree)
        return "unknown"


class FeelitArgumentParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line on stderr and exit code 2.

    argparse's own :meth:`~argparse.ArgumentParser.error` prints the whole usage block
    before the message; here a bad value (``type=float``, ``choices``, a missing argument)
    prints only ``<prog>: error: <message>``, e.g. ``feelit estimate: error: argument
    --model: invalid choice: ...``. Subparsers inherit the class (``add_subparsers``
    defaults ``parser_class`` to the parent's type); ``--help`` is unchanged.
    """

    def error(self, message: str) -> NoReturn:
        one_line = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {one_line}\n")


#: longest error line the dispatcher prints (a message quoting a huge input value is cut here)
MAX_ERROR_CHARS = 400


def _one_line(e: BaseException) -> str:
    """An exception's message on one line of at most :data:`MAX_ERROR_CHARS` characters."""
    s = " ".join(str(e).split())
    return s if len(s) <= MAX_ERROR_CHARS else f"{s[:MAX_ERROR_CHARS]}... ({len(s)} chars)"


def build_parser() -> argparse.ArgumentParser:
    parser = FeelitArgumentParser(
        prog="feelit",
        description="Touch and vision estimation of surface friction: drivers, probing, logs, replay.",
    )
    parser.add_argument("--version", action="version", version=f"feelit {_version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=FeelitArgumentParser)
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from drivers.errors import DriverError

    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as e:  # Ctrl-C (130), or SIGTERM / SIGHUP as probe.signals.StopSignal (143 / 129)
        code = getattr(e, "exit_code", 130)
        print("feelit: interrupted" if code == 130 else f"feelit: stopped by {e}", file=sys.stderr)
        return code
    except DriverError as e:
        print(f"feelit: device error: {_one_line(e)}", file=sys.stderr)
        return 3
    except (ValueError, OSError) as e:  # bad input: one line, no traceback
        if args.verbose >= 2:
            logging.exception("details")
        print(f"feelit: error: {_one_line(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
