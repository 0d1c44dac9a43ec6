"""Child process for the crash tests: log raw + live-filtered F/T at 1 kHz (real time) until killed.

Usage: python logs_crash_child.py PATH [handle]   ("handle": rely on SessionLog's own signal handling)
Prints "writer PID" (the log's writer process) first, then "seq" lines (flushed) every 50 samples so
the parent knows how far it got.
"""
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from drivers.types import WrenchSample  # noqa: E402
from logs import SessionLog  # noqa: E402
from probe.filtering import CausalWrenchFilter, WrenchFilterConfig, log_filter_config  # noqa: E402


def main() -> None:
    path = sys.argv[1]
    cfg = WrenchFilterConfig(cutoff_hz=20.0)
    flt = CausalWrenchFilter(cfg)
    with SessionLog(path) as slog:
        print(f"writer {slog.writer_pid}", flush=True)  # the parent waits for it after killing this one
        log_filter_config(slog, cfg)
        t0 = time.monotonic_ns()
        i = 0
        while True:
            due = t0 + i * 1_000_000
            now = time.monotonic_ns()
            if due > now:
                time.sleep((due - now) * 1e-9)
            s = WrenchSample(time.monotonic_ns(), i, (0.1, 0.2, 10.0 + (i % 100) * 0.01), (0.0, 0.01, 0.0))
            slog.log_wrench(s)
            slog.log_wrench(flt.filter_sample(s), topic="/ft/wrench_filtered")
            if i % 50 == 0:
                print(i, flush=True)
            i += 1


if __name__ == "__main__":
    main()
