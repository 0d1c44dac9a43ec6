"""`feelit probe`: the operator path against mock devices through the same code as a real arm,
and the error cases an operator meets, each with its message and exit code."""
from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from feelit.cli import main


#: the mock cell runs in real time beside the rest of the suite on a 2-core machine: `--mock` relaxes the
#: staleness limits (safety.mock_cell: 100 / 200 / 200 ms of real time, printed and logged).
#: The 20 ms default is meant for a dedicated host; it is tested on the simulated clock
#: (tests/probe/test_safety.py), where a busy machine cannot make it fire.
MOCK_STALE = "safety.mock_cell=true"  # what --mock sets anyway (the relaxed staleness limits)
#: a workspace box for the real-arm path (required there)
WORKSPACE = "-0.6,-0.6,-0.05,0.8,0.6,0.5"


def _feelit(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "feelit", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def test_two_target_session_on_the_mock_cell(tmp_path, ur_host):
    log = tmp_path / "s.mcap"
    r = _feelit("probe", "--mock", "--robot", ur_host, "--mock-speed", "2", "--at", "0.40,0.00,0.0",
                "--at", "0.35,0.10,0.0", "--yes", "--log", str(log), "--set", MOCK_STALE)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = r.stdout
    # the plan with the identities found, then per probe: result, region answer, decision line
    assert "arm:    UR5 serial" in out and "sensor: rft-can" in out
    assert out.count("quality: ok") == 2
    assert out.count("dynamic gait") == 2  # the mock surface's default friction is 0.5 static
    assert "2 of 2 probes gave a measurement" in out
    rr = _feelit("replay", "--check", "--no-progress", str(log))
    assert rr.returncode == 0 and "check passed" in rr.stdout, rr.stdout[-2000:]
    _assert_session_log_is_complete(log)


def _assert_session_log_is_complete(log):
    """What a reader of a real session log needs besides the streams: who the devices were, the
    exact config and table as files, and the live-filtered wrench next to the raw one."""
    import json
    from probe.config import tomllib  # the 3.10-safe import

    from estimator import MaterialTable
    from logs import open_log
    from probe.config import ProbeConfig

    r = open_log(log)
    md = r.metadata()
    assert md["device.arm"]["model"].startswith("UR") and md["device.arm"]["serial"]
    assert md["device.ft"]["kind"] and md["device.ft"]["address"]
    att = {a.name: a for a in r.attachments()}
    cfg = json.loads(att["probe_config.json"].data)
    assert cfg == json.loads(md["probe_config"]["json"])  # the effective config, as run
    # the relaxation is in it: 100 ms of real time at --mock-speed 2 = 0.2 s of the cell's time
    assert cfg["safety"]["mock_cell"] is True and cfg["safety"]["ft_stale_s"] == 0.2
    assert ProbeConfig.from_json(att["probe_config.json"].data.decode()).safety.ft_stale_s == 0.2
    assert md["mock_relaxation"]["safety.ft_stale_s"] == "0.2"
    table = tomllib.loads(att["material_table.toml"].data.decode())
    assert att["material_table.toml"].media_type == "application/toml"
    assert table == tomllib.loads(MaterialTable.builtin_text("friction"))
    raw, flt = r.wrench_arrays("/ft/wrench"), r.wrench_arrays("/ft/wrench_filtered")
    assert len(raw["host_ns"]) > 1000 and np.array_equal(flt["host_ns"], raw["host_ns"])
    # a low-pass: the filtered stream is smoother than the raw one (the mock's noise is white)
    assert np.diff(flt["wrench"][:, 0]).std() < 0.5 * np.diff(raw["wrench"][:, 0]).std()
    assert "wrench_filter /ft/wrench_filtered" in md


def test_dry_run_moves_nothing(tmp_path, ur_host):
    r = _feelit("probe", "--mock", "--robot", ur_host, "--at", "0.4,0,0", "--dry-run",
                "--log", str(tmp_path / "x.mcap"))
    assert r.returncode == 0, r.stderr
    assert "dry run: everything checked, nothing moved" in r.stdout
    assert not (tmp_path / "x.mcap").exists()
    # the sensor's noise at rest, and what it allows, before anything could move: the mock RFT's
    # 0.05 N of noise (mock_hw.world: ft_noise_force_n) at about 1 kHz meets the default goals at the
    # default settings
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("precision of a probe at 10 N, 10 mm/s"))
    noise = float(line.split("this noise (")[1].split(" N")[0])
    assert 0.03 <= noise <= 0.08, line
    assert "goals (static 0.02, kinetic 0.01) met at these settings" in r.stdout


def test_no_terminal_and_no_yes_refuses_to_move(tmp_path, ur_host):
    r = _feelit("probe", "--mock", "--robot", ur_host, "--at", "0.4,0,0", "--log", str(tmp_path / "x.mcap"))
    assert r.returncode == 2
    assert "pass --yes" in r.stderr


def test_robot_unreachable(capsys, ur_host):
    # nothing listens on this loopback address: connection refused
    rc = main(["probe", "--robot", ur_host, f"--workspace={WORKSPACE}", "--ft", "can:virtual:nobody", "--at", "0.4,0,0", "--yes"])
    assert rc == 3
    assert f"no UR controller answers at {ur_host}:30004" in capsys.readouterr().err


@pytest.mark.parametrize("fault, message", [
    ("remote_off", "remote control"),
    ("protective_stop", "PROTECTIVE_STOP"),
])
def test_arm_not_ready(fault, message, capsys, ur_host):
    from mock_hw.ur_controller import MockURController

    host = ur_host
    with MockURController(host=host, remote_control=(fault != "remote_off")) as ctl:
        if fault == "protective_stop":
            ctl.protective_stop("test")
        rc = main(["probe", "--robot", host, f"--workspace={WORKSPACE}", "--ft", "can:virtual:unused", "--at", "0.4,0,0", "--yes"])
    assert rc == 3
    assert message in capsys.readouterr().err


def test_sensor_not_answering(capsys, ur_host):
    from mock_hw.ur_controller import MockURController

    with MockURController(host=ur_host):
        # a CAN bus with no sensor on it
        rc = main(["probe", "--robot", ur_host, f"--workspace={WORKSPACE}", "--ft", "can:virtual:empty-bus", "--at", "0.4,0,0", "--yes"])
    assert rc == 3
    err = capsys.readouterr().err
    assert "device error" in err and "no reply" in err


def test_wrong_sensor_type(capsys, ur_host):
    """Another Modbus device (firmware id not 'F...') at the FT 300's serial address."""
    from mock_hw.ft300 import MockFT300
    from mock_hw.ur_controller import MockURController

    with MockURController(host=ur_host), MockFT300(lambda: (0.0,) * 6, firmware=("XYZ", 1, 0, 0)) as ft:
        rc = main(["probe", "--robot", ur_host, f"--workspace={WORKSPACE}", "--ft", f"serial:{ft.path}", "--at", "0.4,0,0", "--yes"])
    assert rc == 3
    assert "not a Robotiq FT sensor" in capsys.readouterr().err


def test_dry_run_sends_no_motion_command(monkeypatch, capsys, ur_host):
    """--dry-run connects and checks through the real drivers, and no motion call reaches the arm."""
    from drivers.ur import URArm

    def refuse(*a, **k):
        raise AssertionError("a motion command was sent during --dry-run")

    for name in ("move_linear", "speed_linear", "force_mode", "move_until_contact", "zero_ft_sensor"):
        monkeypatch.setattr(URArm, name, refuse)
    rc = main(["probe", "--mock", "--robot", ur_host, "--at", "0.4,0,0", "--dry-run"])
    assert rc == 0
    assert "nothing moved" in capsys.readouterr().out


def test_ctrl_c_stops_the_arm_and_closes_the_log(tmp_path, ur_host):
    """SIGINT (Ctrl-C at the terminal: the whole process group) mid-probe: exit 130, the arm stopped out
    of force mode, the log finished (renamed from .part) and readable, the abort recorded."""
    import os
    import signal
    import time

    from logs import open_log

    log = tmp_path / "c.mcap"
    p = subprocess.Popen([sys.executable, "-m", "feelit", "probe", "--mock", "--robot", ur_host,
                          "--at", "0.4,0,0", "--yes", "--log", str(log), "--set", MOCK_STALE],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    t0 = time.monotonic()
    buf = ""
    while time.monotonic() - t0 < 60:  # wait until the probe is under way (the tare or later)
        line = p.stdout.readline()
        buf += line
        if line.startswith(("  tare", "  contact")):  # the live status line of a running probe
            break
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, buf + out + err[-3000:]
    assert "Traceback" not in err
    assert log.exists() and not log.with_name(log.name + ".part").exists()
    r = open_log(log)
    events = [m.msg for m in r.messages("/probe/events")]
    assert any(e.event == "abort" and "interrupted" in e.detail for e in events)


@pytest.mark.parametrize("text, message", [
    ("[[target]]\nname = 'a'\npoint = [0.4, 0, 0]\n", "unknown key(s) ['point']"),
    ("[[target]]\nname = 'far'\npoint_m = [1.5, 0, 0]\n", "outside the workspace"),
])
def test_bad_targets_file_is_refused_before_anything_connects(tmp_path, capsys, ur_host, text, message):
    t = tmp_path / "t.toml"
    t.write_text(text)
    rc = main(["probe", "--robot", ur_host, f"--workspace={WORKSPACE}", "--ft", "can:virtual:x", "--targets", str(t), "--yes"])
    assert rc == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("source", ["frames", "map"])
def test_probe_with_a_map_updates_and_saves_the_touched_region(tmp_path, source, ur_host):
    """--frames DIR: a map is built from a frame folder; --map DIR: a saved map (from the same
    frames) is opened. Either way the touch updates its region and the map is saved."""
    from estimator import MaterialTable
    from estimator.map import SemanticMap
    from mock_hw.scene import Camera, TableScene, write_synthetic_folder

    table = MaterialTable.friction_rubber()
    scene = TableScene(table, seed=3)
    frames = tmp_path / "frames"
    write_synthetic_folder(frames, scene, scene.views(3), camera=Camera.default(160, 120))
    if source == "map":
        mb = _feelit("map", "build", str(frames), "--out", str(tmp_path / "saved"))
        assert mb.returncode == 0, mb.stderr
        where, saved = ["--map", str(tmp_path / "saved")], tmp_path / "saved"
        assert SemanticMap.load(saved, table).n_touched_voxels == 0
    else:
        # the built map goes beside the log (<log name>-map), never into the input folder
        where, saved = ["--frames", str(frames)], tmp_path / "m-map"
    point = (0.2, 0.1, 0.0)
    r = _feelit("probe", "--mock", "--robot", ur_host, "--mock-speed", "2",
                *where, "--at", ",".join(map(str, point)), "--yes", "--log", str(tmp_path / "m.mcap"),
                "--set", MOCK_STALE)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "voxels: class before->after" in r.stdout and f"map saved to {saved}" in r.stdout
    smap = SemanticMap.load(saved, table)
    assert smap.n_touched_voxels > 0
    from logs import open_log

    (cloud,) = [m.msg for m in open_log(tmp_path / "m.mcap").messages("/map/touched_voxels")]
    assert cloud.width == smap.n_touched_voxels  # one point per touched voxel, logged by default
    q = smap.query([point])
    assert bool(q.touched[0])
    assert not (frames / "map").exists()
    # the touch (the mock surface's friction, 0.5 static) moved the region's friction estimate there
    assert abs(float(q.mean[0]) - 0.5) < abs(float(smap.query([point], use_touches=False).mean[0]) - 0.5)


def test_confirmation_prompt_on_a_terminal_no_moves_nothing(tmp_path, ur_host):
    """Without --yes on a terminal the plan is shown and the operator asked; anything but y/yes
    cancels before anything moves (and no log is written)."""
    import os
    import pty
    import select
    import time

    log = tmp_path / "p.mcap"
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "feelit", "probe", "--mock", "--robot", ur_host,
                          "--at", "0.4,0,0", "--log", str(log)],
                         stdin=slave, stdout=slave, stderr=slave)  # readline prompts on stderr
    os.close(slave)

    def read_until(marker: bytes, seen: bytes, timeout_s: float) -> bytes:
        t0 = time.monotonic()
        while marker not in seen and time.monotonic() - t0 < timeout_s:
            if select.select([master], [], [], 0.5)[0]:
                try:
                    seen += os.read(master, 4096)
                except OSError:  # the child closed the terminal
                    break
        return seen

    try:
        seen = read_until(b"[y/N]", b"", 120)
        assert b"move the arm? [y/N]" in seen, seen[-800:]
        assert b"target" in seen.lower()  # the plan came first
        os.write(master, b"n\n")
        seen = read_until(b"nothing moved", seen, 60)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
        os.close(master)
    assert p.returncode == 0, seen[-800:]
    assert b"cancelled: nothing moved" in seen
    assert not log.exists() and not log.with_name(log.name + ".part").exists()


def test_a_real_arm_needs_a_workspace_box_and_the_mock_refuses_ft(capsys, tmp_path):
    rc = main(["probe", "--robot", "127.0.0.1", "--ft", "can:virtual:x", "--at", "0.4,0,0", "--dry-run"])
    err = capsys.readouterr().err
    assert rc == 2 and "set the workspace box before a real arm moves" in err and err.count("\n") == 1
    assert main(["probe", "--mock", "--ft", "can:virtual:x", "--at", "0.4,0,0", "--dry-run"]) == 2
    assert "--ft with --mock" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("")
    assert main(["probe", "--mock", "--at", "0.4,0,0", "--dry-run", "--log", str(f / "x.mcap")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(["probe", "--mock", "--at", "0.4,0,0", "--dry-run", "--log", str(tmp_path / "a" / "b" / "x.mcap")]) == 2
    assert "does not exist (create it first)" in capsys.readouterr().err and not (tmp_path / "a").exists()
