"""The live view's cost (issue 16): CPU on top of logging, sample-to-socket latency, a stuck viewer.

    python bench/bench_live.py            # 5 interleaved passes of 10 s, 3 probe sessions per row
    python bench/bench_live.py --quick    # 1 pass of 1.5 s, 1 stuck-client session (the suite runs this)

Measures

1. CPU: the session's stream logging in real time, 1 kHz F/T + 500 Hz arm state (the real
   :class:`feelit.session_log.StreamRecorder` into a :class:`logs.SessionLog`, so also ``/tf`` at
   50 Hz), in this process; a generator thread plays the drivers. Process CPU time (all threads:
   the log's writer, the recorder, the SDK's server threads) over wall time, for the same loop
   with no log, with the log alone and with the log + the live server with one client subscribed
   to every channel. The client is a ``websockets`` client speaking the Foxglove WebSocket
   protocol in a **separate process** (a viewer is another program), so its own decoding is not
   counted as the server's; its CPU is printed beside. Passes are interleaved, so that each
   difference compares runs under the same machine load; the median difference is printed.
2. Latency, in a pass of its own (the bookkeeping is not counted in 1): from the moment the log's
   writer hands a record to the live view's tap to the moment the client process receives it
   (``time.monotonic_ns`` in both processes: CLOCK_MONOTONIC is system-wide), p50 and p99 over
   every message the client got; and from the F/T sample's host time (its log time) to the
   socket, which adds the recorder's 10 ms poll and the writer's 10 ms idle poll.
3. A stuck viewer, in this process: a client that subscribes and then never reads (256 KiB
   receive buffer, ``max_queue=1``), 2 kB messages published through the tap: the duration of
   each publishing call and how many of the messages reached the client when it finally read
   (the SDK keeps a bounded backlog per client and drops its oldest messages).
4. The monitor loop: ``feelit probe --mock --live`` sessions without and with a stuck client
   (subscribed to every channel, then never reading): the probe routine's own tick-gap figures
   from each log's ``feelit.probe.0`` metadata (the period is 2 ms).

The figures are measured on whatever else the machine runs at the time: the load average at
the start is printed, and on a shared machine they are "measured under load".
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_logs import _arm, _machine  # noqa: E402  (the same arm state as the logging bench)
from bench_monitor import _free_loopback  # noqa: E402

from drivers.base import Subscription  # noqa: E402
from drivers.types import WrenchSample  # noqa: E402
from feelit.live import SESSION_TOPICS, LiveConfig, LiveView  # noqa: E402
from feelit.live_layout import LAYOUT_TOPICS  # noqa: E402
from feelit.session_log import StreamRecorder, static_transforms  # noqa: E402
from logs import SessionLog, open_log  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"
#: the stuck client in a probe session stops reading once subscribed to these (the arm's channels
#: appear with the first arm sample, the others when the view starts)
STUCK_ON = {"/ft/wrench", "/arm/joint_states", "/tf", "/probe/events"}
#: the stuck client's receive buffer (bytes): set, so that it does not grow to tcp_rmem max and the server's
#: backlog overflows sooner; not tiny, so that its drain at the end is fast (a 4 KiB window crawls)
STUCK_RCVBUF = 256 << 10


class _Source:
    """The driver side of a stream, as :class:`StreamRecorder` subscribes to it."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []

    def subscribe(self, maxsize: int) -> Subscription:
        s: Subscription = Subscription(maxsize, on_close=self._subs.remove)
        self._subs.append(s)
        return s

    def publish(self, item: Any) -> None:
        for s in self._subs:
            s.put(item)


def _streams(seconds: float, slog: SessionLog | None) -> tuple[float, float, int]:
    """Play a 1 kHz F/T + 500 Hz arm cell for ``seconds`` of real time, logged through a
    StreamRecorder when ``slog`` is given; returns (process CPU s, wall s, log drops)."""
    ft, arm = _Source(), _Source()
    rec = None
    if slog is not None:
        rec = StreamRecorder(slog, arm, ft, static=static_transforms(time.monotonic_ns())).start()
    c0, w0 = time.process_time(), time.perf_counter()
    t0 = time.monotonic_ns()
    n = int(seconds * 1000)
    for i in range(n):
        due = t0 + i * 1_000_000
        now = time.monotonic_ns()
        if due > now:
            time.sleep((due - now) * 1e-9)
        now = time.monotonic_ns()
        k = i % 1000
        ft.publish(WrenchSample(now, i, (0.1 * k, -0.2, 10.0 + 1e-3 * k), (0.01, 0.02, -0.03)))
        if i % 2 == 0:
            arm.publish(_arm(i // 2, now))
    dropped = 0
    if rec is not None and slog is not None:
        rec.stop()
        dropped = slog.close().dropped
    return time.process_time() - c0, time.perf_counter() - w0, dropped


# ---------------------------------------------------------------- the client process


def _client(url: str, conn: Any, stop: Any, stuck_on: frozenset[str] | None, record: bool,
            only: frozenset[str] | None = None) -> None:
    """A Foxglove WebSocket client (``websockets``): subscribes to every channel the server
    advertises (``only`` these topics, if given) and receives until ``stop`` is set; ``stuck_on``: stop reading once subscribed to all
    of these topics, until ``stop`` (then drain what is left). Sends back a dict of figures."""
    import struct

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    host, _, port = url.removeprefix("ws://").rpartition(":")
    try:
        sock = socket.create_connection((host, int(port)), timeout=20)
    except OSError as e:  # the session ended (or failed) before the client came up
        conn.send({"counts": {}, "cpu_s": 0.0, "recs": [], "error": str(e)})
        return
    if stuck_on is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, STUCK_RCVBUF)
    subs: dict[int, str] = {}
    counts: dict[str, int] = {}
    recs: list[tuple[str, int, int]] = []
    c0 = time.process_time()
    with connect(url, sock=sock, subprotocols=[SUBPROTOCOL], open_timeout=20, ping_interval=None,
                 max_queue=1 if stuck_on is not None else 64) as ws:
        def take(msg: Any) -> None:
            now = time.monotonic_ns()
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    new = []
                    for ch in m["channels"]:
                        if only is not None and ch["topic"] not in only:
                            continue
                        sid = len(subs) + 1
                        subs[sid] = ch["topic"]
                        new.append({"id": sid, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    conn.send({"subscribed": sorted(subs.values())})
            elif msg[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, t = struct.unpack_from("<IQ", msg, 1)
                topic = subs[sid]
                counts[topic] = counts.get(topic, 0) + 1
                if record:
                    recs.append((topic, t, now))

        try:
            while not stop.is_set():
                if stuck_on is not None and stuck_on <= set(subs.values()):
                    stop.wait()
                    break
                try:
                    take(ws.recv(timeout=0.1))
                except TimeoutError:
                    continue
            while True:  # what is left (a stuck client reading at last)
                try:
                    take(ws.recv(timeout=1.0))
                except TimeoutError:
                    break
        except ConnectionClosed:
            pass
    conn.send({"counts": counts, "cpu_s": time.process_time() - c0, "recs": recs})


class Client:
    """A :func:`_client` in a separate (spawned) process."""

    def __init__(self, url: str, *, stuck_on: set[str] | None = None, record: bool = False,
                 only: frozenset[str] | None = None) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._stop = ctx.Event()
        stuck = None if stuck_on is None else frozenset(stuck_on)
        self._p = ctx.Process(target=_client, args=(url, child, self._stop, stuck, record, only),
                              daemon=True)
        self._p.start()

    def wait_subscribed(self, topics: set[str], timeout_s: float = 60.0) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self._conn.poll(0.1):
                if topics <= set(self._conn.recv()["subscribed"]):
                    return
        raise RuntimeError(f"the client did not subscribe to {sorted(topics)} in {timeout_s:.0f} s")

    def finish(self, timeout_s: float = 60.0) -> dict:
        self._stop.set()
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if not self._conn.poll(0.2):
                continue
            try:
                m = self._conn.recv()
            except EOFError:
                break
            if "counts" in m:
                self._p.join(10)
                return m
        self._p.kill()
        raise RuntimeError("the client process sent no figures")


# ---------------------------------------------------------------- 1 and 2: CPU and latency


def _live_pass(tmp: Path, seconds: float, latency: bool, only: frozenset[str] | None = None
               ) -> tuple[float, float, int, dict, dict[tuple[str, int], int]]:
    """The streams logged and served to one client; (cpu s, wall s, log drops, client figures,
    handed) where ``handed`` maps (topic, log time) to the tap's hand-over time (latency pass)."""
    view = LiveView(LiveConfig(port=0))
    view.advertise(SESSION_TOPICS)
    client = Client(view.url, record=latency, only=only)
    handed: dict[tuple[str, int], int] = {}
    try:
        client.wait_subscribed(set(SESSION_TOPICS) if only is None else set(SESSION_TOPICS) & only)
        slog = SessionLog(tmp / "live.mcap", overwrite=True)
        if latency:
            def tap(topic: str, ros_type: str, data: bytes, log_time_ns: int) -> None:
                handed.setdefault((topic, log_time_ns), time.monotonic_ns())
                view.tap(topic, ros_type, data, log_time_ns)
            slog.add_tap(tap)
        else:
            slog.add_tap(view.tap)
        cpu, wall, dropped = _streams(seconds, slog)
    finally:
        view.close(linger_s=0.3)
    figures = client.finish()
    return cpu, wall, dropped, figures, handed


def _percentiles(values: list[float]) -> tuple[float, float]:
    q = statistics.quantiles(values, n=100, method="inclusive")
    return statistics.median(values), q[98]


def bench_cpu(tmp: Path, seconds: float, passes: int) -> None:
    """Interleaved passes: no log, log alone, log + live with a client on every channel, log + live
    with a client on the shipped layout's topics (what Foxglove subscribes to with that layout)."""
    rows: dict[str, list[float]] = {k: [] for k in ("base", "log", "all", "layout", "client_all", "client_layout",
                                                    "sent_all", "sent_layout")}
    drops = 0
    for _ in range(passes):
        c, w, _d = _streams(seconds, None)
        rows["base"].append(c / w)
        c, w, d = _streams(seconds, SessionLog(tmp / "log.mcap", overwrite=True))
        rows["log"].append(c / w)
        drops += d
        for key, only in (("all", None), ("layout", frozenset(LAYOUT_TOPICS))):
            c, w, d, fig, _ = _live_pass(tmp, seconds, latency=False, only=only)
            rows[key].append(c / w)
            rows["client_" + key].append(fig["cpu_s"] / w)
            rows["sent_" + key].append(sum(fig["counts"].values()) / w)
            drops += d
    log_share = statistics.median(b - a for a, b in zip(rows["base"], rows["log"]))
    for key, what in (("all", "every channel"), ("layout", "the layout's topics")):
        share = statistics.median(b - a for a, b in zip(rows["log"], rows[key]))
        print(f"1. live server CPU on top of logging, 1 kHz F/T + 500 Hz arm, one client subscribed to {what} "
              f"(client in a separate process): {share:.1%} of one core  (goal < 2%); logging alone "
              f"{log_share:.1%}; the client process {statistics.median(rows['client_' + key]):.1%}; "
              f"{statistics.median(rows['sent_' + key]):,.0f} messages/s reached the client; {drops} log drops; "
              f"median of {passes} interleaved pass{'es' if passes > 1 else ''} of {seconds:.0f} s")


def bench_latency(tmp: Path, seconds: float) -> None:
    _c, _w, _d, fig, handed = _live_pass(tmp, seconds, latency=True)
    hand = [(r - handed[(topic, t)]) * 1e-6 for topic, t, r in fig["recs"] if (topic, t) in handed]
    sample = [(r - t) * 1e-6 for topic, t, r in fig["recs"] if topic == "/ft/wrench"]
    h50, h99 = _percentiles(hand)
    s50, s99 = _percentiles(sample)
    print(f"2. latency tap -> client socket (client in a separate process): p50 {h50:.2f} ms, p99 {h99:.2f} ms "
          f"over {len(hand):,} messages; F/T sample -> client socket: p50 {s50:.1f} ms, p99 {s99:.1f} ms "
          f"over {len(sample):,} samples")


# ---------------------------------------------------------------- 3: a stuck client, in process


def bench_stuck_calls(n: int, size: int = 2_000) -> None:
    view = LiveView(LiveConfig(port=0))
    topic, ros_type = "/camera/color", "sensor_msgs/msg/Image"
    view.advertise({topic: ros_type})
    client = Client(view.url, stuck_on={topic})
    try:
        client.wait_subscribed({topic})
        while not view.subscribed(topic):  # the subscribe request reaches the server
            time.sleep(0.01)
        durations = []
        payload = bytes(size)
        for i in range(n):
            t = time.perf_counter()
            view.tap(topic, ros_type, payload, i * 1_000_000)
            durations.append((time.perf_counter() - t) * 1e3)
        got = client.finish()["counts"].get(topic, 0)  # it reads at last
    finally:
        view.close(linger_s=0.0)
    p50, p99 = _percentiles(durations)
    print(f"3. publishing {n:,} messages of {size // 1000} kB to a client that never reads: per call p50 "
          f"{p50 * 1e3:.0f} us, p99 {p99 * 1e3:.0f} us, max {max(durations):.1f} ms; {got:,} of {n:,} reached "
          f"it when it read at last (the rest dropped by the server, oldest first)")


# ---------------------------------------------------------------- 4: the monitor loop with a stuck client


def _probe_session(log: Path, host: str, stuck: bool) -> tuple[int, dict[str, str] | None, dict | None, str]:
    cmd = [sys.executable, "-m", "feelit", "probe", "--mock", "--robot", host, "--at", "0.42,0,0", "--yes",
           "--log", str(log), "--overwrite", "--live", "127.0.0.1:0"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         stdin=subprocess.DEVNULL)
    client = None
    figures = None
    try:
        for line in p.stdout:  # type: ignore[union-attr]
            if line.startswith("live view: ws://"):
                if stuck:
                    client = Client(line.split()[2], stuck_on=STUCK_ON)
                break
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
        if client is not None:
            figures = client.finish()
    meta = None
    if log.exists():
        with open_log(log) as reader:
            meta = reader.metadata().get("feelit.probe.0")
    return p.returncode, meta, figures, (err.strip().splitlines() or [""])[-1]


def bench_monitor(tmp: Path, host: str, sessions: int, rows: tuple[bool, ...] = (False, True)) -> None:
    for stuck in rows:
        ok, p50, p99, gmax, got = 0, [], [], [], []
        for i in range(sessions):
            rc, meta, fig, last = _probe_session(tmp / f"probe{int(stuck)}{i}.mcap", host, stuck)
            ok += rc == 0
            if meta is not None and "loop_p50_gap_ms" in meta:
                p50.append(float(meta["loop_p50_gap_ms"]))
                p99.append(float(meta["loop_p99_gap_ms"]))
                gmax.append(float(meta["loop_max_gap_ms"]))
            elif rc != 0:
                print(f"   session failed (exit {rc}): {last[:200]}")
            if fig is not None and "error" in fig:
                print(f"   the stuck client did not connect: {fig['error']}")
            elif fig is not None:
                got.append(sum(fig["counts"].values()))
        nan = float("nan")
        print(f"4. monitor loop, feelit probe --mock --live, {'a stuck client' if stuck else 'no client    '}: "
              f"{ok} of {sessions} sessions completed; tick gap p50 {statistics.median(p50) if p50 else nan:.1f} ms, "
              f"worst p99 {max(p99) if p99 else nan:.1f} ms, worst max {max(gmax) if gmax else nan:.1f} ms"
              + (f"; the client stopped reading once subscribed, until the session ended: {min(got):,} messages reached it"
                 if got else ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short passes, one session per row")
    ap.add_argument("--host", help="loopback address for the mock UR controller [a free one]")
    args = ap.parse_args()
    seconds, passes, sessions = (1.5, 1, 1) if args.quick else (10.0, 5, 3)
    print(f"machine: {_machine()}; load average at start {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory(prefix="bench_live_") as d:
        tmp = Path(d)
        bench_cpu(tmp, seconds, passes)
        bench_latency(tmp, seconds)
        bench_stuck_calls(6_000 if args.quick else 30_000)
        # the quick mode runs the stuck-client row only (a probe session takes ~20 s)
        bench_monitor(tmp, args.host or _free_loopback(), sessions, (True,) if args.quick else (False, True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
