"""bench/bench_friction.py runs in its quick mode and prints every row and adversarial case.

The figures themselves are the benchmark's business (docs/readme/friction.md); the goals that a
test can hold on a few seeds are asserted in test_friction_hard.py.
"""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import bench_friction  # noqa: E402
from frictiongen import PAIRS, adversarial_cases  # noqa: E402


def test_quick_mode_prints_the_table(capsys):
    assert bench_friction.main(["--quick"]) == 0
    out = capsys.readouterr().out
    rows = [ln for ln in out.splitlines() if ln[:4] in {f"{ms:.2f}" for ms, _ in PAIRS}]
    # the sweep at the defaults (three noise levels on the flange sensor + the UR sensor), then the
    # rows above 0.05 N again at the settings probe.precision recommends for them
    default = [ln for ln in rows if "@" not in ln.split("|")[0]]
    again = [ln for ln in rows if "@" in ln.split("|")[0]]
    assert len(default) == len(PAIRS) * 4 and len(again) == len(PAIRS) * 3
    assert all("mm/s" in ln for ln in again)
    assert all("nan" not in ln.split("|")[2] for ln in rows)  # every row has kinetic figures
    for name, _, _ in adversarial_cases(1):
        assert name in out
    assert "overall coverage" in out
