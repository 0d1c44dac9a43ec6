"""`feelit ft SPEC` and `feelit arm IP` (issue 18): a sensor check and an arm check before anything
moves, against the mock devices through the real drivers."""
from __future__ import annotations

import subprocess
import sys
import time

from feelit.cli import main
from loopback import free_ur_host
from mock_hw.ft300 import MockFT300


def test_ft_reports_identity_rate_noise_and_compensated_values(capsys):
    wrench = (1.0, -2.0, -5.0, 0.01, 0.02, 0.0)
    with MockFT300(lambda: wrench, rate_hz=100.0) as mock:
        rc = main(["ft", f"serial:{mock.path}", "--seconds", "1.5", "--tare"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "sensor: ft300-serial Robotiq FT 300" in out
    rate = float(out.split("rate: ")[1].split()[0])
    assert 80 <= rate <= 110  # the mock streams at 100 Hz; the window's edges cost a sample or two
    assert "drops 0" in out
    # a constant wrench: after the tare the compensated values are zero to the FT 300's resolution
    # (force 1/100 N, torque 1/1000 Nm, manual section 4.4.2) and the noise is nil
    comp = [ln for ln in out.splitlines() if ln.strip().startswith("compensated")]
    assert comp and all(abs(float(x)) <= 0.011 for ln in comp for x in ln.split()[1:])
    mean = [float(x) for x in out.split("mean (raw):")[1].split()[:3]]
    assert mean == [1.0, -2.0, -5.0]
    assert "precision: no noise measured" in out


def test_ft_says_what_the_noise_means_for_a_probe_and_which_settings_reach_the_goals(capsys):
    import numpy as np

    rng = np.random.default_rng(3)
    # 0.3 N of noise on every force axis at 100 Hz: the default probe misses 0.02 (static), slower reaches it
    with MockFT300(lambda: (*(rng.normal(0.0, 0.3, 3) + [0.0, 0.0, -5.0]), 0.0, 0.0, 0.0), rate_hz=100.0) as mock:
        rc = main(["ft", f"serial:{mock.path}", "--seconds", "1.5"])
    out = capsys.readouterr().out
    assert rc == 0, out
    line = next(ln for ln in out.splitlines() if ln.startswith("precision of a probe at 10 N, 10 mm/s"))
    static = float(line.split("static +-")[1].split(",")[0])
    assert static > 0.02
    rec = next(ln for ln in out.splitlines() if ln.startswith("settings that"))
    assert "--set drag.speed_mm_s=" in rec
    with MockFT300(lambda: (0.0, 0.0, -5.0, 0.0, 0.0, 0.0), rate_hz=100.0) as mock:
        assert main(["ft", f"serial:{mock.path}", "--goal-static", "0"]) == 2
        assert "--goal-static" in capsys.readouterr().err
        assert main(["ft", f"serial:{mock.path}", "--tip-stiffness", "-5"]) == 2
        assert "--tip-stiffness" in capsys.readouterr().err


def test_ft_on_a_missing_port_is_a_device_error(capsys):
    assert main(["ft", "serial:/dev/nonexistent-feelit", "--seconds", "1"]) == 3
    assert "device error" in capsys.readouterr().err


def test_arm_reads_identity_modes_and_pose_without_uploading_a_script(capsys):
    host = free_ur_host()
    p = subprocess.Popen([sys.executable, "-m", "feelit", "mock", "ur", "--host", host, "--seconds", "60"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert "mock UR controller ready" in line, line + p.stderr.read()
        rc = main(["arm", host])
        out = capsys.readouterr().out
        assert rc == 0, out
        assert "UR5 serial 20235500042 software 5.11.1.108318" in out
        assert "robot RUNNING, safety NORMAL" in out and "remote control on" in out
        assert "TCP:     x +0.4000 y +0.0000 z +0.2000 m" in out  # the mock controller's start pose
    finally:
        p.terminate()
        out, _ = p.communicate(timeout=30)
    assert "0 script uploads" in out  # nothing was uploaded: a pendant program would keep running


def test_arm_unreachable_says_which_address_and_port_and_what_to_check(capsys):
    t0 = time.monotonic()
    assert main(["arm", free_ur_host()]) == 3
    err = capsys.readouterr().err
    assert "no UR controller answers at" in err and ":29999" in err and "powered on" in err
    assert time.monotonic() - t0 < 10
