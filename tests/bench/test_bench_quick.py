"""Every bench script runs to the end in its ``--quick`` mode (the same code path, small sizes)
and prints its figures, so that no benchmark rots between `make bench` runs. Nothing here
judges the figures: timing belongs to the scripts, not to pass/fail tests."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from loopback import free_ur_host

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted((ROOT / "bench").glob("bench_*.py"))

#: per script: lines that carry its figures (a number where the figure goes)
FIGURES = {
    "bench_drivers.py": [r"RFT two-frame decoder : +[\d,]+ CAN frames/s", r"FT 300 stream parser +: +[\d,]+ frames/s",
                         r"RFT 1 kHz over virtual .*received [\d,]+ of [\d,]+ sent",
                         r"RFT 1 kHz over slcan .*received [\d,]+ of [\d,]+ sent",
                         r"FT 300 100 Hz over a pty .*received [\d,]+ of [\d,]+ sent"],
    "bench_estimator.py": [r"touch: RegionBelief\.touch \(model B, exact\) .* [\d.]+ M +[\d.]+ M",
                           r"query: RegionBelief\.class_probs \(model B\) .* [\d.]+ M +[\d.]+ M",
                           r"touch: PopulationBelief\.touch \(model A, mean\) .* [\d.]+ M"],
    "bench_look.py": [r"look of \d+ views .*: [\d.]+ s wall, [\d.]+ s of the cell's time",
                      r"integration [\d.]+ ms a frame"],
    "bench_live.py": [r"1\. live server CPU on top of logging.*: -?[\d.]+% of one core",
                      r"2\. latency tap -> client socket .*p50 [\d.]+ ms, p99 [\d.]+ ms",
                      r"3\. publishing [\d,]+ messages .* max [\d.]+ ms; [\d,]+ of [\d,]+ reached it",
                      r"4\. monitor loop, .*a stuck client: \d of 1 sessions completed; tick gap p50 (nan|[\d.]+) ms"],
    "bench_logs.py": [r"1\. SessionLog WrenchStamped writes/s .*: [\d,]+/s", r"3\. live session .*logging CPU in the client -?[\d.]+%",
                      r"4\. replay of a .*= [\d,]+x real time"],
    "bench_friction.py": [r"overall coverage: static [\d.]+ / [\d.]+, kinetic [\d.]+ / [\d.]+",
                          r"worst over +(ft|ur) [\d.]+ N: static [\d.]+, kinetic [\d.]+"],
    "bench_segment.py": [r"network input 640x480: median [\d.]+ ms, best [\d.]+ ms per frame"],
    "bench_property_models.py": [r"worst oracle - mixture gap [+-][\d.]+ pp"],
    "bench_monitor.py": [r"one full gc.collect\(\) in a probe client after start-up: [\d.]+ ms",
                         r"gc paused during probes: yes; .*: \d+ of 1 sessions completed .* tick gap p50 [\d.]+ ms"],
    "bench_map.py": [r"block res +8, .*: [\d.]+ ms/frame", r"touch of a 100,000-voxel region .*: [\d.]+ ms new voxels",
                     r"memory per million voxels, k = 8: [\d.]+ MB"],
    "bench_map_log.py": [r"query_voxels: +[\d.]+ ms", r"SessionLog write\+close: *[\d.]+ ms"],
    "bench_plan.py": [r"planner +[\d.]+ +[\d.]+ +[\d.]+", r"planner - ground truth at K=6: class accuracy [+-][\d.]+ pp",
                      r"plan over a [\d,]+-voxel map: [\d.]+ s"],
    "bench_probe.py": [r"extraction: .*median [\d.]+ ms", r"worst at 0\.05 N: static [\d.]+, kinetic [\d.]+"],
    "bench_rtde.py": [r"received +\d+ samples = [\d.]+ /s", r"latency mock send -> ArmState stamp: median \d+ us"],
    "bench_vision_touch.py": [r"chosen correlation rho = [\d.]+: worst accuracy gap to the oracle [\d.]+ pp"],
}


def test_every_script_has_its_figures_listed():
    assert {p.name for p in SCRIPTS} == set(FIGURES)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_bench_quick_runs_and_prints_its_figures(script):
    if script.name == "bench_rtde.py":
        pytest.importorskip("rtde_control")
    args = [sys.executable, str(script), "--quick"]
    if script.name in ("bench_rtde.py", "bench_monitor.py", "bench_look.py", "bench_live.py"):
        args += ["--host", free_ur_host()]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run(args, capture_output=True, text=True, timeout=400, cwd=ROOT, env=env,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    for pattern in FIGURES[script.name]:
        assert re.search(pattern, r.stdout), f"{script.name} --quick did not print /{pattern}/:\n{r.stdout[-3000:]}"
