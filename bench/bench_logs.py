"""Session log benchmarks (issue 3): write rate, writer floor, live CPU share, replay speed.

    .venv/bin/python bench/bench_logs.py                 # the figures in docs/readme/logs.md
    .venv/bin/python bench/bench_logs.py --quick         # smaller sizes, a few seconds

Measures

1. sustained ``WrenchStamped`` writes/s through ``SessionLog`` from one producer thread:
   N samples logged as fast as the producer can, timed until ``close()`` returns (all of
   them serialised, compressed and on disk; the drop count must be 0), with the struct fast
   path and with ``mcap_ros2``'s encoder only (``fast_cdr=False``);
2. the floor: the raw ``mcap`` writer adding the same N pre-serialised messages, and the
   ratio of (1) to it;
3. CPU share of logging a simulated live session in real time: 1 kHz F/T + 500 Hz arm
   state + 5 Hz camera (640x480 rgb8 colour, 16UC1 depth, mono8 labels, camera info);
   process CPU time with logging minus the same loop without logging, over wall time;
4. replay speed for a 10-minute log of 1 kHz raw F/T + its live-filtered stream + 500 Hz arm
   state: ``open_log`` + ``run_replay`` (one-pass numpy decode of all high-rate streams,
   re-filtering, bit comparison) + ``arm_states()``, as a multiple of real time; for
   reference the per-message ``mcap_ros2`` decode rate on the same file.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from drivers.types import ArmState, RobotMode, SafetyMode, WrenchSample  # noqa: E402
from logs import SessionLog, open_log  # noqa: E402
from logs import messages as M  # noqa: E402


def _machine() -> str:
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor()
    return f"{os.cpu_count()} cores, {model}, Python {platform.python_version()}"


def _samples(n: int, t0: int = 10**9) -> list[WrenchSample]:
    rng = np.random.default_rng(0)
    f = rng.normal(size=(n, 6))
    return [WrenchSample(t0 + i * 1_000_000, i, tuple(f[i, :3]), tuple(f[i, 3:])) for i in range(n)]


def bench_writes(tmp: Path, n: int, fast: bool) -> float:
    samples = _samples(n)
    p = tmp / f"w{int(fast)}.mcap"
    if p.exists():
        p.unlink()
    slog = SessionLog(p, queue_size=n + 10, fast_cdr=fast)
    t = time.perf_counter()

    def produce():
        lw = slog.log_wrench
        for s in samples:
            lw(s)

    th = threading.Thread(target=produce)
    th.start()
    th.join()
    st = slog.close()
    dt = time.perf_counter() - t
    assert st.dropped == 0 and st.messages == n, st
    return n / dt


def bench_raw(tmp: Path, n: int) -> float:
    from mcap.writer import CompressionType, Writer

    from logs import fastcdr, schema

    data = fastcdr.flat_encoder("ft_sensor", 6)(1, 2, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    p = tmp / "raw.mcap"
    t = time.perf_counter()
    with open(p, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start("ros2", "bench")
        sid = w.register_schema("geometry_msgs/msg/WrenchStamped", "ros2msg",
                                schema.full_definition("geometry_msgs/msg/WrenchStamped").encode())
        ch = w.register_channel("/ft/wrench", "cdr", sid)
        add = w.add_message
        for i in range(n):
            add(ch, 10**9 + i * 1_000_000, data, 10**9 + i * 1_000_000, i)
        w.finish()
    return n / (time.perf_counter() - t)


def _arm(i: int, t: int) -> ArmState:
    return ArmState(t, i, (0.4 + 1e-6 * i, 0.1, 0.2, 0.1, 3.0, -0.2), (0.005, 0.0, 0.0, 0.0, 0.0, 0.0),
                    (0.0, -1.57, 1.2, -1.2, -1.57, 0.3), RobotMode.RUNNING, SafetyMode.NORMAL,
                    (1.0, 2.0, -3.0, 0.1, 0.2, 0.3), i * 0.002, (0.1, 0.2, 0.3, 0.4, 0.5, 0.6), True)


def _live_loop(seconds: float, slog: SessionLog | None, camera: bool = True) -> tuple[float, float]:
    """Real-time 1 kHz loop; returns (cpu s, wall s) of this process."""
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:480, 0:640]
    color = np.stack([(xx * 255 // 640), (yy * 255 // 480), np.full_like(xx, 90)], axis=2).astype(np.uint8)
    depth = (600 + (xx // 8) + rng.integers(0, 4, size=xx.shape)).astype(np.uint16)
    labels = ((xx // 160) + 4 * (yy // 240)).astype(np.uint8)
    info = M.CameraInfo(0, "camera_color_optical_frame", 480, 640, "plumb_bob", (0.0,) * 5,
                        (600.0, 0, 320.0, 0, 600.0, 240.0, 0, 0, 1), (1, 0, 0, 0, 1, 0, 0, 0, 1),
                        (600.0, 0, 320.0, 0, 0, 600.0, 240.0, 0, 0, 0, 1, 0))
    f = rng.normal(size=(1000, 6))
    c0, w0 = time.process_time(), time.perf_counter()
    t0 = time.monotonic_ns()
    i = 0
    n = int(seconds * 1000)
    while i < n:
        due = t0 + i * 1_000_000
        now = time.monotonic_ns()
        if due > now:
            time.sleep((due - now) * 1e-9)
        now = time.monotonic_ns()
        s = WrenchSample(now, i, tuple(f[i % 1000, :3]), tuple(f[i % 1000, 3:]))
        if slog is not None:
            slog.log_wrench(s)
        if i % 2 == 0:
            a = _arm(i // 2, now)
            if slog is not None:
                slog.log_arm_state(a)
        if camera and i % 200 == 0:
            imgs = (M.Image.from_array(now, "camera_color_optical_frame", color, "rgb8"),
                    M.Image.from_array(now, "camera_depth_optical_frame", depth, "16UC1"),
                    M.Image.from_array(now, "camera_color_optical_frame", labels, "mono8"))
            if slog is not None:
                slog.write("/camera/color", imgs[0], now)
                slog.write("/camera/depth", imgs[1], now)
                slog.write("/camera/labels", imgs[2], now)
                slog.write("/camera/info", info, now)
        i += 1
    if slog is not None:
        slog.close()
    return time.process_time() - c0, time.perf_counter() - w0


def bench_live(tmp: Path, seconds: float, base: tuple[float, float], fast: bool = True, compression: str = "zstd",
               camera: bool = True, writer: str = "process") -> tuple[float, float, float, int]:
    """CPU share of one core spent on logging in the logging process, (cpu with logging - cpu of the
    same loop without) / wall, and in its writer process (0 with ``writer="thread"``)."""
    p = tmp / f"live{int(fast)}{compression}{int(camera)}{writer}.mcap"
    if p.exists():
        p.unlink()
    slog = SessionLog(p, fast_cdr=fast, compression=compression, writer=writer)
    cpu, wall = _live_loop(seconds, slog, camera)
    st = slog.stats()
    base_cpu_per_s = base[0] / base[1]
    share = cpu / wall - base_cpu_per_s
    child = (slog.writer_process_cpu_s or 0.0) / wall
    return share, child, p.stat().st_size / wall, st.dropped


def make_long_log(path: Path, seconds: float) -> None:
    from probe.filtering import CausalWrenchFilter, WrenchFilterConfig, log_filter_config

    cfg = WrenchFilterConfig(cutoff_hz=30.0)
    flt = CausalWrenchFilter(cfg)
    rng = np.random.default_rng(2)
    n = int(seconds * 1000)
    f = rng.normal(size=(4096, 6)) * 0.05
    with SessionLog(path, queue_size=50_000) as slog:
        log_filter_config(slog, cfg)
        t0 = 10**9
        for i in range(n):
            t = t0 + i * 1_000_000
            v = f[i % 4096]
            s = WrenchSample(t, i, (float(v[0]), float(v[1]), 10.0 + float(v[2])), (float(v[3]), float(v[4]), float(v[5])))
            while slog.backlog > 40_000:  # offline generation: wait for the writer instead of dropping
                time.sleep(0.001)
            slog.log_wrench(s)
            slog.log_wrench(flt.filter_sample(s), topic="/ft/wrench_filtered")
            if i % 2 == 0:
                slog.log_arm_state(_arm(i // 2, t))
    assert slog.stats().dropped == 0


def bench_replay(path: Path, seconds: float) -> dict[str, float]:
    from probe.replay import run_replay

    import scipy.signal  # noqa: F401  (warm the imports: the figure is decoding + recomputing)

    out: dict[str, float] = {}
    times, cpus = [], []
    for _ in range(3):
        t, c = time.perf_counter(), time.process_time()
        r = open_log(path)
        rep = run_replay(r)
        arm = r.arm_states()
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        assert rep.comparisons and all(c.equal for c in rep.comparisons), rep.comparisons
        assert len(arm) == int(seconds * 500)
        r.close()
    dt = min(times)
    out["replay_s"] = dt
    out["replay_x"] = seconds / dt
    out["replay_median_x"] = seconds / sorted(times)[1]
    out["replay_cpu_x"] = seconds / min(cpus)
    # reference: every message decoded one by one with mcap_ros2 (whole file; the readers
    # break up every chunk anyway, so a prefix would not be cheaper)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    t = time.perf_counter()
    count = 0
    with open(path, "rb") as fh:
        rd = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _ in rd.iter_decoded_messages(log_time_order=False):
            count += 1
    dt = time.perf_counter() - t
    out["mcap_ros2_x"] = seconds / dt
    out["mcap_ros2_us"] = dt / count * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n = 5_000 if args.quick else 200_000
    live_s = 1.0 if args.quick else 10.0
    long_s = 5.0 if args.quick else 600.0
    tmp = Path(tempfile.mkdtemp(prefix="bench_logs_"))
    try:
        print(f"machine: {_machine()}; load average at start {os.getloadavg()[0]:.1f} "
              "(best of 3 passes for the rates)")
        # interleaved passes, so that each ratio compares runs under the same machine load
        pairs = [(bench_writes(tmp, n, True), bench_raw(tmp, n)) for _ in range(3)]
        fast = max(p[0] for p in pairs)
        raw = max(p[1] for p in pairs)
        ratio = sorted(p[0] / p[1] for p in pairs)[1]
        slow = max(bench_writes(tmp, n // 4, False) for _ in range(3))
        print(f"1. SessionLog WrenchStamped writes/s (producer thread -> file closed): "
              f"{fast:,.0f}/s with the struct fast path, {slow:,.0f}/s with mcap_ros2's encoder only  (goal >= 20,000)")
        print(f"2. raw mcap writer, pre-serialised bytes: {raw:,.0f}/s; SessionLog/raw in the same pass: "
              f"median {ratio:.0%} (passes: {', '.join(f'{a / b:.0%}' for a, b in pairs)})")
        base = _live_loop(live_s, None, camera=True)
        base_nocam = _live_loop(live_s, None, camera=False)
        for label, kw, b in (("struct fast path, zstd", {}, base),
                             ("struct fast path, zstd", {"writer": "thread"}, base),
                             ("struct fast path, zstd, no camera", {"camera": False}, base_nocam),
                             ("struct fast path, zstd, no camera", {"camera": False, "writer": "thread"}, base_nocam),
                             ("struct fast path, lz4", {"compression": "lz4"}, base),
                             ("mcap_ros2 encoder only, zstd", {"fast": False}, base)):
            share, child, bps, dropped = bench_live(tmp, live_s, b, **kw)
            where = ("written on a thread of the client" if kw.get("writer") == "thread"
                     else f"writer process; it used {child:.1%} of a core")
            print(f"3. live session 1 kHz F/T + 500 Hz arm"
                  f"{' + 5 Hz 640x480 rgb/depth/labels' if kw.get('camera', True) else ''} ({label}, {where}), "
                  f"{live_s:.0f} s: logging CPU in the client {share:.1%} of one core, {bps / 1e6:.2f} MB/s to disk, "
                  f"{dropped} dropped  (goal < 5%)")
        p = tmp / "long.mcap"
        t = time.perf_counter()
        make_long_log(p, long_s)
        gen = time.perf_counter() - t
        size = p.stat().st_size
        rr = bench_replay(p, long_s)
        print(f"4. replay of a {long_s:.0f} s log (1 kHz raw + filtered F/T, 500 Hz arm state; {size / 1e6:.0f} MB, "
              f"written in {gen:.0f} s): {rr['replay_s']:.2f} s = {rr['replay_x']:,.0f}x real time (median of 3: "
              f"{rr['replay_median_x']:,.0f}x; by CPU time {rr['replay_cpu_x']:,.0f}x)  (goal >= 500x); "
              f"mcap_ros2 per-message decoding ({rr['mcap_ros2_us']:.0f} us/message) would be {rr['mcap_ros2_x']:.1f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
