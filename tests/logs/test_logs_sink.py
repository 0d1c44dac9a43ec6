"""logs.sink: the MCAP writer in a process of its own (SessionLog(writer="process"), the default)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from drivers.types import WrenchSample
from logs import SessionLog, open_log

ROOT = Path(__file__).resolve().parents[2]


def _wait_gone(pid: int, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while Path(f"/proc/{pid}").exists():
        try:  # reap it if it is our child (it is not when it belonged to a killed client)
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return
        except ChildProcessError:
            pass
        try:
            if Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z":
                return
        except OSError:
            return
        assert time.monotonic() < end, f"writer process {pid} still running"
        time.sleep(0.02)


def _samples(n: int, t0: int = 1_000_000_000) -> list[WrenchSample]:
    return [WrenchSample(t0 + i * 1_000_000, i, (0.1, 0.2, 10.0 + i * 1e-3), (0.0, 0.01, 0.0)) for i in range(n)]


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_both_writers_write_the_same_records(tmp_path, writer):
    """The same calls give the same records, metadata and attachment whichever process writes."""
    path = tmp_path / f"{writer}.mcap"
    with SessionLog(path, writer=writer, metadata={"m": {"k": "v"}}) as slog:
        assert (slog.writer_pid is None) == (writer == "thread")
        for s in _samples(300):
            slog.log_wrench(s)
        slog.add_attachment("a.txt", b"hello", "text/plain")
        assert slog.flush(10)
    r = open_log(path)
    assert r.complete and not r.problems
    w = r.wrench("/ft/wrench")
    assert list(w["seq"]) == list(range(300))
    assert w["fz"][299] == pytest.approx(10.299, abs=1e-12)
    assert r.metadata()["m"] == {"k": "v"}
    assert r.metadata()["feelit.log_stats"]["messages"] == "300"
    assert [a.name for a in r.attachments()] == ["a.txt"]
    r.close()


def test_client_killed_the_writer_process_keeps_every_record_it_was_sent(tmp_path):
    """A client logs 300 samples, waits until its writer thread has handed them over, and is
    killed (SIGKILL) before any chunk was closed (flush every 60 s). The writer process closes the
    open chunk at the end of its pipe: all 300 are in the ``.part``. (Written on the client's
    thread, the open chunk dies with the client and the file has none of them.)"""
    path = tmp_path / "killed.mcap"
    code = textwrap.dedent(f"""
        import os, signal, sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from drivers.types import WrenchSample
        from logs import SessionLog
        slog = SessionLog({str(path)!r}, flush_interval_s=60)
        print(slog.writer_pid, flush=True)
        for i in range(300):
            slog.log_wrench(WrenchSample(1_000_000_000 + i * 1_000_000, i, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0)))
        while slog.backlog:
            time.sleep(0.01)
        time.sleep(0.2)  # the writer thread commits its batch at the end of each pass (~10 ms)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == -signal.SIGKILL, p.stderr
    _wait_gone(int(p.stdout.split()[0]))
    part = path.with_name("killed.mcap.part")
    assert part.exists() and not path.exists()
    with pytest.warns(RuntimeWarning, match="unfinished"):
        r = open_log(part)
    assert list(r.wrench("/ft/wrench")["seq"]) == list(range(300))
    r.close()


def test_writer_process_ignores_the_signals_the_client_handles(tmp_path):
    """Ctrl-C, SIGTERM and a hang-up go to the client, which closes the log; sent to the writer
    process itself they change nothing, and the file closes cleanly."""
    path = tmp_path / "sig.mcap"
    with SessionLog(path) as slog:
        pid = slog.writer_pid
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            os.kill(pid, sig)
        for s in _samples(100):
            slog.log_wrench(s)
        assert slog.flush(10)
        assert Path(f"/proc/{pid}").exists()
    r = open_log(path)
    assert r.complete and len(r.wrench("/ft/wrench")) == 100
    r.close()


def test_writer_process_killed_the_close_raises_and_keeps_the_part(tmp_path):
    """The writer process dies (SIGKILL): the log's next hand-over fails, close() raises OSError
    naming it, and what was written before stays in the ``.part``."""
    path = tmp_path / "dead.mcap"
    slog = SessionLog(path)
    for s in _samples(100):
        slog.log_wrench(s)
    assert slog.flush(10)  # these are in the file as a closed chunk
    os.kill(slog.writer_pid, signal.SIGKILL)
    _wait_gone(slog.writer_pid)
    for s in _samples(100, t0=2_000_000_000):
        slog.log_wrench(s)
    with pytest.raises(OSError, match="log writer process"):
        slog.close()
    part = path.with_name("dead.mcap.part")
    assert part.exists() and not path.exists()
    with pytest.warns(RuntimeWarning, match="unfinished"):
        r = open_log(part)
    assert len(r.wrench("/ft/wrench")) == 100
    r.close()


def test_unknown_writer_refused(tmp_path):
    with pytest.raises(ValueError, match="writer must be"):
        SessionLog(tmp_path / "x.mcap", writer="thread-pool")
    assert not list(tmp_path.iterdir())  # refused before touching the disk
