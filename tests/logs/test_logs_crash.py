"""Crash safety: a child logging at 1 kHz is killed; everything but the last ~second is readable."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from logs import open_log
from logs.cli import recover
from feelit.cli import main as feelit

CHILD = Path(__file__).with_name("logs_crash_child.py")


def _run_until(path: Path, min_seq: int) -> tuple[subprocess.Popen, int]:
    p = subprocess.Popen([sys.executable, str(CHILD), str(path)], stdout=subprocess.PIPE, text=True)
    last = -1
    assert p.stdout is not None
    for line in p.stdout:
        if line.startswith("writer "):
            p.writer_pid = None if line.split()[1] == "None" else int(line.split()[1])  # type: ignore[attr-defined]
            continue
        last = int(line)
        if last >= min_seq:
            break
    return p, last


def _wait_writer_gone(p: subprocess.Popen) -> None:
    """After the client is killed its writer process writes what it was sent and exits: wait for it."""
    pid = getattr(p, "writer_pid", None)
    end = time.monotonic() + 20
    while pid is not None and Path(f"/proc/{pid}").exists():
        try:
            if Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z":
                break
        except OSError:
            break
        assert time.monotonic() < end, "the writer process did not end"
        time.sleep(0.02)


def test_sigkill_loses_at_most_about_a_second(tmp_path, capsys):
    path = tmp_path / "crash.mcap"
    p, reported = _run_until(path, 2000)  # about 2 s of logging
    p.kill()  # SIGKILL: no handler, no atexit, no flush
    p.wait(10)
    _wait_writer_gone(p)
    assert reported >= 2000
    part = path.with_name("crash.mcap.part")
    assert part.exists() and not path.exists()  # a crashed session is recognisable by its name

    with pytest.warns(RuntimeWarning, match="unfinished"):
        r = open_log(part)
    assert not r.complete
    raw = r.wrench("/ft/wrench")
    total = sum(t.count for t in r.topics.values())
    # the child had logged at least `reported` samples; its writer process keeps all it was sent
    # (batches every ~10 ms; with the writer on a thread of the client, chunks close every 0.5 s: at
    # 1 kHz up to ~500 lost), plus the writer thread's latency on a loaded host; the issue allows ~1 s
    assert raw["seq"][-1] >= reported - 1000
    assert list(raw["seq"]) == list(range(len(raw)))  # nothing lost before the tail
    r.close()

    # feelit info works on the crashed file
    assert feelit(["info", str(part)]) == 0
    out = capsys.readouterr().out
    assert "UNFINISHED" in out and "/ft/wrench" in out and "unknown (the session did not close" in out
    # replay works and the live filter is reproduced bit for bit on what survived
    assert feelit(["-v", "replay", str(part), "--check"]) == 0
    out = capsys.readouterr().out
    assert "bit-exact" in out and "check passed" in out

    # recover: a finished file that the independent reader opens
    out_path, n, problems = recover(part)
    assert out_path == path and n == total
    from rosbags.highlevel import AnyReader

    with AnyReader([out_path]) as ar:
        assert sum(1 for _ in ar.messages()) == n
    r2 = open_log(out_path)
    assert r2.complete and not r2.problems
    assert r2.metadata()["feelit.recovery"]["source_complete"] == "false"
    # the recovered file passes the checks of `mcap doctor --strict-message-order` (log times in
    # order across the file, chunk times, message indexes, statistics)
    from logs.doctor import check_file

    rep = check_file(out_path)
    assert rep.ok, rep.errors[:5]
    assert rep.messages == n and rep.has_statistics


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_sigint_close_the_file(tmp_path, sig):
    path = tmp_path / f"sig{int(sig)}.mcap"
    p, reported = _run_until(path, 300)
    os.kill(p.pid, sig)
    p.wait(20)
    assert path.exists() and not path.with_name(path.name + ".part").exists()
    r = open_log(path)
    assert r.complete and not r.problems
    raw = r.wrench("/ft/wrench")
    assert raw["seq"][-1] >= reported  # drained, nothing lost
    assert r.metadata()["feelit.log_stats"]["clean_close"] == "true"
