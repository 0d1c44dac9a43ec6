"""The controller-side force ceiling (drivers.ur_guard) and the mock controller that runs it.

The script tests use a small body with ur_rtde's two anchors (and the real fetched script,
which ``make setup`` puts into the venv); the system test runs ur_rtde against the mock
controller: the client commands a motion into the table and then does nothing more (it
has hung), and only the controller's guard can stop the arm.
"""
from __future__ import annotations

import math
import time

import pytest

from drivers.ur_guard import (GUARD_REGISTER, GuardState, GuardUnavailable, control_script_path,
                              guarded_control_script, parse_guard_ceiling)
from mock_hw.ur_script import find_force_guard, looks_like_control_script

BODY = """# HEADER_BEGIN
    global reg_offset_int = 0
    def rtde_cmd():
      return read_input_integer_register(0 + reg_offset_int)
    end
    def process_cmd(cmd):
      return cmd != 255
    end
# HEADER_END

# NODE_CONTROL_LOOP_BEGINS
        keep_running = True
        while keep_running:
            cmd = rtde_cmd()
            keep_running = process_cmd(cmd)
            sync()
        end
# NODE_CONTROL_LOOP_ENDS
"""


def test_the_guard_goes_between_the_header_and_the_main_loop():
    s = guarded_control_script(BODY, 55.0)
    lines = s.splitlines()
    assert lines[0] == "def rtde_control():" and lines[-1] == "end"
    i_header, i_thread = lines.index("# HEADER_END"), lines.index("    thread feelit_guard():")
    i_loop = lines.index("# NODE_CONTROL_LOOP_BEGINS")
    i_run = next(i for i, ln in enumerate(lines) if ln.strip() == "feelit_guard_thrd = run feelit_guard()")
    i_while = next(i for i, ln in enumerate(lines) if ln.strip() == "while keep_running:")
    # defined after the header (reg_offset_int exists), started before the first command is read
    assert i_header < i_thread < i_loop < i_run < i_while
    assert "global feelit_guard_ceiling_n = 55.000" in s
    assert f"write_output_integer_register({GUARD_REGISTER} + reg_offset_int, {int(GuardState.TRIPPED)})" in s
    assert s.count("halt") == 1 and "get_tcp_force()" in s
    # every line of the original body is still there, in order
    body_lines = [ln for ln in BODY.splitlines()]
    it = iter(lines)
    assert all(any(ln == x for x in it) for ln in body_lines)
    assert parse_guard_ceiling(s) == 55.0 and parse_guard_ceiling(BODY) is None


def test_the_mock_controller_reads_the_guard_as_written():
    """The mock's own reader of an upload (mock_hw.ur_script.find_force_guard) agrees with the writer."""
    g = find_force_guard(guarded_control_script(BODY, 72.5))
    assert g is not None and g.ceiling_n == 72.5 and g.register == GUARD_REGISTER
    assert find_force_guard("def rtde_control():\n" + BODY + "end\n") is None
    # defined but never started: no guard runs
    never_run = guarded_control_script(BODY, 50.0).replace("feelit_guard_thrd = run feelit_guard()", "")
    assert find_force_guard(never_run) is None


@pytest.mark.parametrize("body, match", [
    (BODY.replace("# HEADER_END\n", ""), "0 '# HEADER_END'"),
    (BODY + "# NODE_CONTROL_LOOP_BEGINS\n", "2 '# NODE_CONTROL_LOOP_BEGINS'"),
    ("def rtde_control():\n" + BODY + "end\n", "program wrapper"),
])
def test_an_unknown_script_layout_is_refused_not_patched(body, match):
    with pytest.raises(GuardUnavailable, match=match):
        guarded_control_script(body, 60.0)
    with pytest.raises(GuardUnavailable, match="already contains"):
        guarded_control_script(guarded_control_script(BODY, 60.0)[len("def rtde_control():\n"):-len("end\n")],
                               60.0)


@pytest.mark.parametrize("ceiling", [0.0, -5.0, 501.0, math.nan])
def test_ceiling_out_of_range(ceiling):
    with pytest.raises(ValueError, match="ceiling"):
        guarded_control_script(BODY, ceiling)


def test_the_fetched_ur_rtde_script_takes_the_guard():
    """The script ``make setup`` fetched (ur_rtde's sdist) has the anchors; the result is still
    ur_rtde's control script (the mock recognises it) with a guard the mock finds."""
    body = control_script_path().read_text(encoding="utf-8")
    s = guarded_control_script(body, 60.0)
    assert looks_like_control_script(s)
    g = find_force_guard(s)
    assert g is not None and g.ceiling_n == 60.0
    # the version-dependent lines ('$5.4 ...') are left for ur_rtde's own pre-processing
    assert s.count("$") == body.count("$") > 0


def test_missing_script_file_names_the_fix(monkeypatch, tmp_path):
    monkeypatch.setenv("FEELIT_UR_RTDE_SCRIPT", str(tmp_path / "nope.script"))
    with pytest.raises(GuardUnavailable, match="no such file"):
        control_script_path()
    monkeypatch.delenv("FEELIT_UR_RTDE_SCRIPT")
    with pytest.raises(GuardUnavailable, match="make setup"):
        control_script_path("0.0.0-not-a-version")


# ---------------------------------------------------------------------- on the mock controller
def test_the_controller_halts_a_motion_into_the_table_that_the_client_no_longer_watches():
    pytest.importorskip("rtde_control")
    from drivers.ur import URArm
    from loopback import free_ur_host
    from mock_hw.clock import ScaledClock
    from mock_hw.ur_controller import MockURController
    from mock_hw.world import ContactWorld, WorldConfig

    h = free_ur_host()
    clock = ScaledClock(1.0)
    ceiling_n, speed_m_s = 30.0, 0.02
    cfg = WorldConfig(initial_pose=(0.4, 0.0, 0.003, math.pi, 0.0, 0.0), ur_noise_force_n=0.0,
                      ur_noise_torque_nm=0.0)
    with MockURController(h, world=ContactWorld(cfg, seed=3), clock=clock) as ctl:
        # no RTDE watchdog: the guard alone must stop it
        with URArm(h, clock=clock, controller_force_ceiling_n=ceiling_n) as arm:
            s0 = arm.state()
            assert s0.program_running and s0.guard_state == GuardState.ARMED
            assert ctl.stats()["guard_ceiling_n"] == ceiling_n
            # straight down into the table; then the client "hangs": it sends nothing more
            arm.speed_linear((0.0, 0.0, -speed_m_s, 0.0, 0.0, 0.0), 1.0)
            t0 = time.monotonic()
            s = arm.state()
            while time.monotonic() - t0 < 5.0 and s.program_running:
                time.sleep(0.01)
                s = arm.state()
            assert not s.program_running, "the guard did not halt the program"
            assert s.guard_state == GuardState.TRIPPED
            time.sleep(0.1)  # the stop has finished: the arm is at rest
            st = ctl.stats()
            assert "feelit guard" in st["script_end_reason"]
            fn_rest = math.hypot(*arm.state().tcp_wrench[:3])
            # the guard checks once per control tick: between the last check below the ceiling and the
            # stop, the tool travels at most speed x (longest tick gap this host gave the mock) plus
            # the stop's own distance (v^2 / 2a at the script exit's 10 m/s^2), into 20 N/mm of table
            k_n_m = cfg.normal_stiffness_n_m
            travel_m = speed_m_s * st["max_tick_gap_ms"] * 1e-3 + speed_m_s ** 2 / (2 * 10.0)
            bound = ceiling_n + k_n_m * travel_m + 0.5
            assert ceiling_n < st["guard_peak_n"] <= bound, (st["guard_peak_n"], bound)
            assert fn_rest <= bound, (fn_rest, bound)
            assert not ctl.world.in_force_mode
