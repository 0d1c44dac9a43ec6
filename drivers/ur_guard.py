"""A force ceiling that runs on the UR controller itself, beside ur_rtde's control script.

The client's safety monitor (``probe.routine``) watches the external F/T sensor every
2 ms, but it runs in host Python: a frozen, swapped-out or crashed client watches
nothing. ur_rtde's RTDE watchdog (``URArm(watchdog_hz=...)``) already stops the program
when the client stops talking; it does not stop a motion the client still kicks but no
longer judges. This module adds the missing controller-side check: a URScript thread,
``feelit_guard``, started by the control script's main loop, that reads the arm's own
TCP force every control cycle (``get_tcp_force()``: 2 ms on e-Series, 8 ms on CB3) and
ends the program (``halt``) when its magnitude exceeds a ceiling. Ending the program
stops the arm and leaves force mode, with no help from the host.

How the thread gets there: ur_rtde uploads its control script (``rtde_control.script``,
compiled into the library) when it connects, and can replace it with a script file
(``RTDEControlInterface.setCustomScriptFile``), which it pre-processes the same way
(version-dependent lines, register offsets). The compiled-in text is not readable from
Python, so ``make setup`` fetches the same version's script from ur_rtde's source
distribution on the package index (:func:`fetch_control_script`, checked against the
index's sha256); :func:`guarded_control_script` wraps it as ur_rtde does
(``def rtde_control(): ... end``) and inserts the guard at two anchors ur_rtde's own
script carries (``# HEADER_END`` and ``# NODE_CONTROL_LOOP_BEGINS``). A script without
those anchors is refused (:class:`GuardUnavailable`), never patched blindly.

What the client sees: the guard writes ``output_int_register_12`` (plus ur_rtde's register
offset): :attr:`GuardState.ARMED` when it starts, :attr:`GuardState.TRIPPED` before it
halts. ur_rtde's script itself uses output int registers 0-2; its receive interface reads
the user range 12-19 (36-43 with upper-range registers), of which this takes the first. ``URArm`` reads it into
:attr:`drivers.types.ArmState.guard_state`.

Limits of the check (say them to users): ``get_tcp_force`` on a CB3 is estimated from the
joint currents (roughly +-10 N); on e-Series it comes from the built-in flange sensor. The
ceiling must therefore sit well above the client's own force limit (the probe config keeps
at least 5 N between them); it is a backstop for when the client cannot act, not the
primary limit. The UR safety system's own force limit (PolyScope safety settings, 150 N by
default on e-Series) stays the last line.
"""
from __future__ import annotations

import argparse
import hashlib
import io
import logging
import os
import re
import sys
import tarfile
import urllib.parse
import urllib.request
from pathlib import Path

from .types import GuardState

__all__ = ["GUARD_REGISTER", "GuardState", "GuardUnavailable", "control_script_path", "fetch_control_script",
           "guarded_control_script", "installed_ur_rtde_version", "parse_guard_ceiling"]

log = logging.getLogger(__name__)

#: ``output_int_register_<12 + offset>`` carries :class:`GuardState` (the first of ur_rtde's user range)
GUARD_REGISTER = 12
#: the control script ur_rtde ships, inside its sdist
_SDIST_MEMBER = "scripts/rtde_control.script"
#: where ``make setup`` puts the fetched script: ``<sys.prefix>/share/feelit/ur_rtde-<version>/``
_SHARE = Path("share") / "feelit"
#: an explicit script file (tests, air-gapped set-ups)
ENV_SCRIPT = "FEELIT_UR_RTDE_SCRIPT"

_HEADER_END = "# HEADER_END"
_LOOP_BEGINS = "# NODE_CONTROL_LOOP_BEGINS"
#: the line the mock controller (and a reader) finds the ceiling on
_CEILING_RE = re.compile(r"^\s*global feelit_guard_ceiling_n\s*=\s*([0-9.]+)\s*$", re.MULTILINE)


class GuardUnavailable(RuntimeError):
    """The controller-side guard cannot be built (no script file, unknown script layout)."""


def installed_ur_rtde_version() -> str:
    """The installed ur_rtde distribution's version (e.g. ``"1.6.5"``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ur_rtde")
    except PackageNotFoundError as e:
        raise GuardUnavailable("ur_rtde is not installed") from e


def control_script_path(version: str | None = None) -> Path:
    """The ur_rtde control script file for ``version`` (default: the installed one).

    ``$FEELIT_UR_RTDE_SCRIPT`` wins when set; otherwise the copy ``make setup`` fetched
    into ``<sys.prefix>/share/feelit/ur_rtde-<version>/rtde_control.script``.
    """
    env = os.environ.get(ENV_SCRIPT)
    if env:
        p = Path(env)
        if not p.is_file():
            raise GuardUnavailable(f"${ENV_SCRIPT} = {env}: no such file")
        return p
    version = version or installed_ur_rtde_version()
    p = Path(sys.prefix) / _SHARE / f"ur_rtde-{version}" / "rtde_control.script"
    if not p.is_file():
        raise GuardUnavailable(f"ur_rtde {version}'s control script is not at {p}: run `make setup` (it fetches it "
                               f"from ur_rtde's source distribution) or `python -m drivers.ur_guard fetch`")
    return p


def _indent_block(lines: list[str], indent: str) -> str:
    return "".join(indent + ln + "\n" if ln else "\n" for ln in lines)


def guarded_control_script(body: str, force_ceiling_n: float) -> str:
    """ur_rtde's control script ``body`` (the file's text) as a complete program with the guard.

    ``force_ceiling_n``: the guard halts the program when ``norm(get_tcp_force()[0:3])``
    (N, at the TCP) exceeds it. Raises :class:`GuardUnavailable` when ``body`` is not a
    script with ur_rtde's anchors, :class:`ValueError` for a ceiling outside (0, 500] N.
    """
    if not (0.0 < force_ceiling_n <= 500.0):
        raise ValueError(f"controller force ceiling must be in (0, 500] N, got {force_ceiling_n}")
    if "def rtde_control():" in body:
        raise GuardUnavailable("the script already has its program wrapper: expected the body of "
                               "ur_rtde's rtde_control.script")
    for anchor in (_HEADER_END, _LOOP_BEGINS):
        n = body.count(anchor)
        if n != 1:
            raise GuardUnavailable(f"ur_rtde's control script has {n} '{anchor}' lines (expected 1): "
                                   f"unknown script layout, the guard is not inserted")
    if "feelit_guard" in body:
        raise GuardUnavailable("the control script already contains a feelit guard")
    reg = f"{GUARD_REGISTER} + reg_offset_int"
    # the definitions go after the header (reg_offset_int is defined there), the start before the loop
    definition = [
        "",
        "# feelit controller-side force ceiling (drivers/ur_guard.py)",
        f"global feelit_guard_ceiling_n = {force_ceiling_n:.3f}",
        "thread feelit_guard():",
        f"  write_output_integer_register({reg}, {int(GuardState.ARMED)})",
        "  while True:",
        "    feelit_f = get_tcp_force()",
        "    feelit_fn = norm([feelit_f[0], feelit_f[1], feelit_f[2]])",
        "    if feelit_fn > feelit_guard_ceiling_n:",
        f"      write_output_integer_register({reg}, {int(GuardState.TRIPPED)})",
        '      textmsg("feelit guard: TCP force over the ceiling, N: ", feelit_fn)',
        "      halt",
        "    end",
        "    sync()",
        "  end",
        "end",
    ]
    start = ["", "# feelit: start the force ceiling before the first command is read",
             "feelit_guard_thrd = run feelit_guard()"]
    head, rest = body.split(_HEADER_END, 1)
    rest_line, tail = rest.split("\n", 1)
    pre, post = tail.split(_LOOP_BEGINS, 1)
    loop_line, after = post.split("\n", 1)
    out = (head + _HEADER_END + rest_line + "\n" + _indent_block(definition, "    ") + pre + _LOOP_BEGINS + loop_line
           + "\n" + _indent_block(start, "        ") + after)
    if not out.endswith("\n"):
        out += "\n"
    return "def rtde_control():\n" + out + "end\n"


def parse_guard_ceiling(script: str) -> float | None:
    """The ceiling (N) of a guarded script, or None when it has no guard (the mock controller's reader)."""
    m = _CEILING_RE.search(script)
    if m is None or "run feelit_guard()" not in script:
        return None
    return float(m.group(1))


# ---------------------------------------------------------------------- fetching
def _index_url() -> str:
    return os.environ.get("PIP_INDEX_URL", "https://pypi.org/simple").rstrip("/")


def fetch_control_script(version: str | None = None, dest_root: Path | None = None, *,
                         timeout_s: float = 60.0) -> Path:
    """Download ur_rtde ``version``'s sdist from the package index, check its sha256, extract the
    control script (and the licence beside it) into ``dest_root/ur_rtde-<version>/``.

    ``dest_root`` defaults to ``<sys.prefix>/share/feelit``. Returns the script's path; an
    existing file is kept. Raises :class:`GuardUnavailable` on any failure (one line).
    """
    version = version or installed_ur_rtde_version()
    dest_root = dest_root or Path(sys.prefix) / _SHARE
    dest = dest_root / f"ur_rtde-{version}"
    script = dest / "rtde_control.script"
    if script.is_file():
        return script
    name = f"ur_rtde-{version}.tar.gz"
    page_url = f"{_index_url()}/ur-rtde/"
    try:
        with urllib.request.urlopen(page_url, timeout=timeout_s) as r:
            page = r.read().decode("utf-8", errors="replace")
        m = re.search(r'href="([^"]*' + re.escape(name) + r')#sha256=([0-9a-f]{64})"', page)
        if m is None:
            raise GuardUnavailable(f"{page_url} lists no {name} with a sha256")
        url = urllib.parse.urljoin(page_url, m.group(1))
        with urllib.request.urlopen(url, timeout=timeout_s) as r:
            data = r.read()
    except OSError as e:
        raise GuardUnavailable(f"cannot fetch {name} from {page_url}: {e}") from e
    digest = hashlib.sha256(data).hexdigest()
    if digest != m.group(2):
        raise GuardUnavailable(f"{name}: sha256 {digest} does not match the index's {m.group(2)}")
    prefix = f"ur_rtde-{version}/"
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tf:
            member = tf.extractfile(prefix + _SDIST_MEMBER)
            lic = tf.extractfile(prefix + "LICENSE")
            if member is None:
                raise GuardUnavailable(f"{name} has no {_SDIST_MEMBER}")
            text = member.read()
            licence = lic.read() if lic is not None else b""
    except (tarfile.TarError, KeyError) as e:
        raise GuardUnavailable(f"{name}: {e}") from e
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "LICENSE").write_bytes(licence)
    tmp = script.with_suffix(".part")
    tmp.write_bytes(text)
    tmp.replace(script)
    log.info("fetched ur_rtde %s's control script (%d bytes, sdist sha256 %s) to %s", version, len(text), digest,
             script)
    return script


def main(argv: list[str] | None = None) -> int:
    """``python -m drivers.ur_guard fetch [--version V] [--dest DIR]``: fetch the control script."""
    p = argparse.ArgumentParser(prog="python -m drivers.ur_guard", description=main.__doc__)
    p.add_argument("command", choices=["fetch", "path"])
    p.add_argument("--version", default=None, help="ur_rtde version (default: the installed one)")
    p.add_argument("--dest", type=Path, default=None, help="root folder (default: <sys.prefix>/share/feelit)")
    args = p.parse_args(argv)
    try:
        if args.command == "fetch":
            path = fetch_control_script(args.version, args.dest)
        else:
            path = control_script_path(args.version)
    except GuardUnavailable as e:
        print(f"drivers.ur_guard: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
