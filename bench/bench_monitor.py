"""The safety monitor's period on a loaded host: N ``feelit probe --mock`` sessions with the shipped
defaults while a busy loop keeps one of the two cores busy, with the garbage collector paused
during probes (the default) and, for comparison, not paused (``--set safety.pause_gc=false``).

Prints per setting: sessions completed (a measurement and exit 0), the aborts, and the monitor's
tick gaps over all probes (median of the sessions' p50, the largest p99 and the largest gap; the
period is 2 ms). The figures come from each log's ``feelit.probe.<id>`` metadata (the routine's
own tick-gap histogram). Also the cost of one full collection in a client process after start-up
(what a probe would see without the pause).

    python bench/bench_monitor.py            # 20 sessions per setting (about 15 min)
    python bench/bench_monitor.py --quick    # 1 session, collector paused (the suite runs this)
    python bench/bench_monitor.py --gc paused --rt   # the cell and the client's real-time threads under SCHED_FIFO
"""
from __future__ import annotations

import argparse
import gc
import json
import multiprocessing as mp
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _busy(stop: "mp.synchronize.Event") -> None:
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


#: ``--rt``: the whole mock cell (controller, sensor, client) under SCHED_FIFO at this priority, as real
#: devices are not on the host's scheduler at all, and the client's monitor, F/T reader and arm poller at
#: ``safety.rt_priority`` = RT_CLIENT above it
RT_CELL, RT_CLIENT = 10, 20


def _session(log: Path, pause_gc: bool, host: str, rt: bool = False) -> tuple[int, dict[str, str] | None, str]:
    from logs import open_log

    cmd = [sys.executable, "-m", "feelit", "probe", "--mock", "--robot", host, "--at", "0.42,0,0", "--yes",
           "--log", str(log), "--overwrite"]
    if not pause_gc:
        cmd += ["--set", "safety.pause_gc=false"]
    if rt:
        cmd = ["chrt", "-f", str(RT_CELL), *cmd, "--set", f"safety.rt_priority={RT_CLIENT}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    meta = None
    if log.exists():
        with open_log(log) as reader:
            meta = reader.metadata().get("feelit.probe.0")
    return r.returncode, meta, (r.stderr.strip().splitlines() or [""])[-1]


def _thread_group(name: str) -> str:
    """Thread names without their per-run parts (the UR host, a port, a counter)."""
    import re

    return re.sub(r"-(\d+\.){3}\d+|-\d+$|\(.*\)", "", name)


def _free_loopback() -> str:
    import socket

    for last in range(60, 250):
        host = f"127.0.0.{last}"
        try:
            for port in (30004, 29999, 30003, 30002):
                with socket.socket() as s:
                    s.bind((host, port))
        except OSError:
            continue
        return host
    raise RuntimeError("no free loopback address for the mock UR controller")


def _gc_cost_ms() -> float:
    """One full collection in a process that imported what a probe client imports."""
    code = ("import time, gc, numpy, scipy.signal, open3d, feelit.cli, probe.routine, logs.writer, drivers.ur\n"
            "t = time.perf_counter(); gc.collect(); print((time.perf_counter() - t) * 1e3)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    return float(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one session per setting")
    ap.add_argument("--sessions", type=int, default=20)
    ap.add_argument("--no-load", action="store_true", help="no busy loop beside the sessions")
    ap.add_argument("--host", help="loopback address for the mock UR controller [a free one]")
    ap.add_argument("--gc", choices=["both", "paused", "running"], default="both",
                    help="which collector setting(s) to run [both]")
    ap.add_argument("--rt", action="store_true",
                    help=f"run the mock cell under SCHED_FIFO {RT_CELL} (chrt; needs CAP_SYS_NICE) and the client's "
                         f"real-time threads at safety.rt_priority = {RT_CLIENT}")
    args = ap.parse_args()
    if args.rt:
        probe = subprocess.run(["chrt", "-f", str(RT_CELL), "true"], capture_output=True, text=True)
        if probe.returncode != 0:
            print(f"--rt: chrt -f {RT_CELL} is not allowed here ({probe.stderr.strip()[:120]}); nothing run")
            return 2
    n = 1 if args.quick else args.sessions
    print(f"one full gc.collect() in a probe client after start-up: {_gc_cost_ms():.1f} ms")
    stop = mp.Event()
    busy = None if args.no_load else mp.Process(target=_busy, args=(stop,), daemon=True)
    if busy is not None:
        busy.start()
    host = args.host or _free_loopback()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            settings = {"both": (True, False), "paused": (True,), "running": (False,)}[args.gc]
            for pause in ((True,) if args.quick else settings):
                codes, p50, p99, gmax, aborts = [], [], [], [], []
                threads: dict[str, list[float]] = {}
                causes: list[dict[str, float]] = []
                t0 = time.monotonic()
                for i in range(n):
                    rc, meta, last = _session(Path(tmp) / f"s{i}.mcap", pause, host, args.rt)
                    codes.append(rc)
                    if meta is not None:
                        if meta.get("aborted"):
                            aborts.append(meta["aborted"].split(":")[0])
                        if "loop_p50_gap_ms" in meta:
                            p50.append(float(meta["loop_p50_gap_ms"]))
                            p99.append(float(meta["loop_p99_gap_ms"]))
                        gmax.append(float(meta.get("loop_max_gap_ms", "nan")))
                        if "loop_gap_causes_ms" in meta:
                            causes.append(json.loads(meta["loop_gap_causes_ms"]))
                        for name, pct in json.loads(meta.get("loop_thread_cpu_pct", "{}")).items():
                            threads.setdefault(_thread_group(name), []).append(float(pct))
                    elif rc != 0:
                        aborts.append(f"exit {rc}: {last[:80]}")
                ok = sum(c == 0 for c in codes)
                print(f"gc paused during probes: {'yes' if pause else 'no '}; {'one core busy' if busy else 'no load'}"
                      f"{f'; SCHED_FIFO cell {RT_CELL} / client {RT_CLIENT}' if args.rt else ''}: "
                      f"{ok} of {n} sessions completed in {time.monotonic() - t0:.0f} s; tick gap p50 "
                      f"{statistics.median(p50) if p50 else float('nan'):.1f} ms, worst p99 "
                      f"{max(p99) if p99 else float('nan'):.1f} ms, worst max {max(gmax) if gmax else float('nan'):.1f} ms, "
                      f"median max {statistics.median(gmax) if gmax else float('nan'):.1f} ms; "
                      f"{sum(g < 10.0 for g in gmax)} of {len(gmax)} with every gap under 10 ms"
                      + (f"; aborts: {', '.join(sorted(set(aborts)))}" if aborts else ""))
                if threads:
                    top = sorted(((statistics.median(v), k) for k, v in threads.items()), reverse=True)[:8]
                    print("  client threads during a probe (median % of one core): "
                          + ", ".join(f"{k} {m:.1f}" for m, k in top)
                          + f"; all threads {sum(m for m, _ in top):.1f}")
                if causes:
                    worst = max(causes, key=lambda c: c["longest_gap"])
                    print(f"  where the longest gap went (worst session, ms): {worst['longest_gap']:.1f} = the period + "
                          f"{worst['longest_gap_cpu']:.1f} own CPU + {worst['longest_gap_os_wait']:.1f} waiting for a "
                          f"core + {worst['longest_gap_lock_wait']:.1f} waiting for the interpreter lock + "
                          f"{worst['longest_gap_blocked']:.1f} blocked in a call")
                    print("  per session, the longest wait for a core / for the interpreter lock / in a call (ms): "
                          f"median {statistics.median(c['max_os_wait'] for c in causes):.1f} / "
                          f"{statistics.median(c['max_lock_wait'] for c in causes):.1f} / "
                          f"{statistics.median(c['max_blocked'] for c in causes):.1f}, worst "
                          f"{max(c['max_os_wait'] for c in causes):.1f} / "
                          f"{max(c['max_lock_wait'] for c in causes):.1f} / "
                          f"{max(c['max_blocked'] for c in causes):.1f}")
    finally:
        stop.set()
        if busy is not None:
            busy.join(5)
    gc.collect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
