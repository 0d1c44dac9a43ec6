"""Safety of the routine on the simulated cell: every abort stops the arm, leaves force mode,
retracts when it is safe, and records why."""
import pytest

from drivers.types import SafetyMode
from mock_hw.world import Patch
from probe.config import ProbeConfig, Target
from probe.routine import ProbeInterrupted, run_probe
from simprobe import TARGET, rig_for

CFG = ProbeConfig()
PERIOD_NS = int(CFG.safety.control_period_s * 1e9)


def _stopped(rig):
    return (not rig.world.in_force_mode and rig.world.is_steady()
            and max(abs(v) for v in rig.world.tcp_speed()) == 0.0)


def _first_cmd_after(rig, name, t_ns):
    return min(t for t, n in rig.arm.commands if n == name and t >= t_ns)


def test_over_force_aborts_within_one_control_period_and_retracts():
    # a 2 mm step in the drag path: entering it adds 2 mm * 20 kN/m = 40 N to the 10 N preload
    step = Patch(0.41, 0.6, -0.2, 0.2, 0.5, 0.4, name="step", height_m=0.002)
    rig = rig_for(0.5, 0.4, 0.05, seed=2, patches=(Patch(0.2, 0.41, -0.2, 0.2, 0.5, 0.4), step))
    first_over = []

    def watch(t_ns):
        if not first_over and rig.world.contact_wrench()[2] > CFG.safety.max_normal_force_n:
            first_over.append(t_ns)

    rig.clock.add_tick(watch)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "over_force" and res.abort.phase == "slide"
        assert "normal force" in res.abort.detail
        t_stop = _first_cmd_after(rig, "force_mode_stop", first_over[0])
        # the sample over the limit is published in the tick it happens; the next check is at most
        # one control period later, and the stop is the first thing the abort does
        assert t_stop - first_over[0] <= PERIOD_NS
        assert res.abort.retracted
        assert _stopped(rig)
        # the tip pressed 0.5 mm into the base surface when it met the step; it backs off 20 mm from there
        assert rig.world.tcp_pose()[2] == pytest.approx(-0.0005 + CFG.safety.abort_retract_mm * 1e-3, abs=3e-4)
        assert not rig.world.in_contact and rig.world.safety_mode() == SafetyMode.NORMAL
    assert res.friction is None and res.measurement is None


def test_sensor_going_silent_mid_drag_stops_the_arm():
    rig = rig_for(0.5, 0.4, 0.05, seed=3)
    silenced = []

    def status(st):
        if st.phase == "slide" and st.travel_mm > 10.0 and not silenced:
            rig.ft.silence()
            silenced.append(rig.clock.monotonic_ns())

    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
        assert res.abort.kind == "stale_ft" and res.abort.phase == "slide"
        t_stop = _first_cmd_after(rig, "stop_linear", silenced[0])
        # stale after 20 ms of silence, noticed at the next control period
        assert t_stop - silenced[0] <= int(CFG.safety.ft_stale_s * 1e9) + 2 * PERIOD_NS
        assert _first_cmd_after(rig, "force_mode_stop", silenced[0]) <= t_stop
        assert _stopped(rig)
        assert res.abort.retracted  # moving away from the surface is safe without the sensor


def test_arm_state_stream_stalling_mid_drag_stops_the_arm():
    rig = rig_for(0.5, 0.4, 0.05, seed=10)

    def status(st):
        if st.phase == "slide" and st.travel_mm > 10.0:
            rig.arm.silence()

    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
        assert res.abort.kind == "stale_arm" and res.abort.phase == "slide"
        assert not res.abort.retracted  # a move it cannot watch is not attempted
        assert not rig.world.in_force_mode
        rig.clock.sleep(0.01)  # stopL at 3 m/s^2 from 10 mm/s takes 3.3 ms
        assert rig.world.is_steady()


def test_no_surface_within_travel_fails_cleanly():
    rig = rig_for(0.5, 0.4, 0.05, seed=4, surface_z_m=-0.05)  # the table is 50 mm lower than expected
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
        assert res.abort.kind == "no_contact"
        assert "no contact within 10 mm" in res.abort.detail
        assert "force_mode" not in rig.arm.motion_commands
        assert res.abort.retracted and _stopped(rig)
        # the search went 5 mm (search start) + 10 mm (max travel) below the stand-off start, no further
        assert rig.world.tcp_pose()[2] > -0.0105 + CFG.safety.abort_retract_mm * 1e-3 - 1e-3


def test_target_outside_workspace_refused_before_moving():
    rig = rig_for()
    with rig:
        with pytest.raises(ValueError, match="outside the workspace"):
            run_probe(rig.arm, rig.ft, CFG, Target((1.5, 0.0, 0.0)), clock=rig.clock)
        with pytest.raises(ValueError, match="above safety.max_normal_force_n"):
            run_probe(rig.arm, rig.ft, CFG.with_overrides({"load.target_force_n": 60.0}), TARGET, clock=rig.clock)
        assert rig.arm.commands == []


def test_protective_stop_mid_drag_aborts_without_moving_further():
    rig = rig_for(0.5, 0.4, 0.05, seed=5)

    def status(st):
        if st.phase == "slide" and st.travel_mm > 8.0 and rig.world.safety_mode() == SafetyMode.NORMAL:
            rig.world.trigger_protective_stop("test: operator pressed the pendant stop")

    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
        assert res.abort.kind == "protective_stop" and res.abort.phase == "slide"
        assert not res.abort.retracted  # a protective stop must be cleared by a person first
        assert not rig.world.in_force_mode and not rig.arm.in_force_mode
        assert rig.world.is_steady()
        phases = [(e.phase, e.event) for e in res.events]
        assert ("slide", "abort") in phases and ("retract", "enter") not in phases


def test_exception_in_the_loop_aborts_and_leaves_force_mode():
    rig = rig_for(0.5, 0.4, 0.05, seed=6)

    def status(st):
        if st.phase == "preload":
            raise RuntimeError("display crashed")

    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
        assert res.abort.kind == "error" and "display crashed" in res.abort.detail
        assert res.abort.phase == "preload"
        assert _stopped(rig) and res.abort.retracted


def test_keyboard_interrupt_stops_and_raises_with_the_result():
    rig = rig_for(0.5, 0.4, 0.05, seed=7)

    def status(st):
        if st.phase == "slide" and st.travel_mm > 5.0:
            raise KeyboardInterrupt

    with rig:
        with pytest.raises(ProbeInterrupted) as ei:
            run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
        res = ei.value.result
        assert res.abort.kind == "interrupted" and res.abort.phase == "slide"
        assert _stopped(rig) and res.abort.retracted  # off the surface, at rest, force mode left


def test_load_that_never_settles_times_out():
    # force-mode speed limit so low that 10 N is not reached in the load timeout
    cfg = CFG.with_overrides({"load.max_speed_mm_s": 0.01, "load.timeout_s": 0.5})
    rig = rig_for(0.5, 0.4, 0.05, seed=8)
    with rig:
        res = run_probe(rig.arm, rig.ft, cfg, TARGET, clock=rig.clock)
        assert res.abort.kind == "load_failed" and "did not settle" in res.abort.detail
        assert _stopped(rig) and res.abort.retracted


def test_surface_higher_than_expected_aborts_the_fast_descent():
    """An 8 mm step under the target (expected surface at z = 0): the 100 mm/s descent to 5 mm above the
    expected surface meets it; the guard aborts on the contact, long before the 40 N limit."""
    x, y, _ = TARGET.point_m
    block = Patch(x - 0.05, x + 0.1, y - 0.05, y + 0.05, 0.5, 0.4, name="block", height_m=0.008)
    rig = rig_for(0.5, 0.4, 0.05, seed=4, patches=(block,))
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "early_contact"
        assert res.abort.retracted and _stopped(rig)
        # peak contact force stayed far below the over-force limit
        assert max(abs(v) for v in rig.world.contact_wrench()[:3]) < 1.0
    assert res.measurement is None


def test_surface_ending_mid_drag_aborts_on_travel_in_force_mode():
    """The drag runs off an edge into a 30 mm deep trough: force mode would follow the lost contact
    down at its speed limit; the depth guard aborts within max_travel_mm of the expected surface."""
    x, y, _ = TARGET.point_m
    trough = Patch(x + 0.012, x + 0.2, y - 0.2, y + 0.2, 0.5, 0.4, name="trough", height_m=-0.03)
    rig = rig_for(0.5, 0.4, 0.05, seed=5, patches=(trough,))
    deepest = []
    rig.clock.add_tick(lambda t: deepest.append(rig.world.tcp_pose()[2]))
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "over_travel", res.abort
        assert _stopped(rig)
    # the limit plus what the stop needs at the 20 mm/s force-mode speed limit (< 1 mm)
    assert min(deepest) > -(CFG.safety.max_travel_mm + 1.0) * 1e-3


def test_sensor_mounted_upside_down_is_caught_in_the_contact_search():
    """The config says the sensor axes match the tool's, the sensor is really rotated by pi about x:
    pressing reads as a negative normal force, which must abort rather than drive on."""
    cfg = CFG.with_overrides({"tool.sensor_rotvec_rad": [3.141592653589793, 0.0, 0.0]})
    rig = rig_for(0.5, 0.4, 0.05, seed=6)
    with rig:
        res = run_probe(rig.arm, rig.ft, cfg, TARGET, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "sensor_sign", res.abort
        assert _stopped(rig)


def test_target_normal_the_tool_does_not_face_is_refused():
    tilted = Target(TARGET.point_m, (0.0, 0.5, 0.866))
    with pytest.raises(ValueError, match="deg away from the target's inward normal"):
        CFG.validate(tilted)


def _stall_once_in_the_slide(rig, stall_s):
    """A status callback that, once 10 mm into the drag, blocks the control loop for ``stall_s``
    of simulated time while the cell runs on (the arm keeps sliding, the sensor keeps streaming)."""
    stalled = []

    def status(st):
        if st.phase == "slide" and st.travel_mm > 10.0 and not stalled:
            stalled.append(rig.clock.monotonic_ns())
            rig.clock.sleep(stall_s)

    return status, stalled


def test_control_loop_stalling_longer_than_the_arm_limit_aborts():
    rig = rig_for(0.5, 0.4, 0.05, seed=12)
    status, stalled = _stall_once_in_the_slide(rig, 0.15)  # > max(100 ms, 5 x 20 ms)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
        assert res.abort is not None and res.abort.kind == "overrun" and res.abort.phase == "slide"
        assert "did not run for 15" in res.abort.detail  # 150 ms + one period
        # the stop is sent in the first tick after the stall, before anything else
        t_stop = _first_cmd_after(rig, "force_mode_stop", stalled[0])
        assert t_stop - stalled[0] <= int(0.15e9) + 2 * PERIOD_NS
        assert _stopped(rig) and res.abort.retracted
    assert res.loop is not None and res.loop.max_gap_ms == pytest.approx(150 + PERIOD_NS * 1e-6, abs=0.01)


def test_short_stall_is_counted_not_fatal():
    rig = rig_for(0.5, 0.4, 0.05, seed=12)
    status, stalled = _stall_once_in_the_slide(rig, 0.06)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock, status_cb=status)
    assert res.abort is None and stalled
    assert res.loop.late_ticks == 1 and res.loop.max_gap_ms == pytest.approx(60 + PERIOD_NS * 1e-6, abs=0.01)


def test_loop_timing_is_recorded_and_clean_on_a_perfect_clock():
    rig = rig_for(0.5, 0.4, 0.05, seed=12)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
    assert res.abort is None
    # the simulated clock advances only in the loop's own sleep: every gap is exactly one period
    assert res.loop.late_ticks == 0 and res.loop.max_gap_ms == pytest.approx(PERIOD_NS * 1e-6, abs=1e-6)
    assert res.loop.ticks > 1000


def _cell_with_a_box_between(seed):
    """Start above (0.4, 0, 0) at the stand-off; a 40 mm tall box (taller than the 30 mm stand-off)
    stands across y = 0.04..0.08 m; the next target is at (0.4, 0.12, 0) behind it."""
    low = (Patch(0.2, 0.6, -0.2, 0.04, 0.5, 0.4, name="near"), Patch(0.2, 0.6, 0.08, 0.2, 0.5, 0.4, name="far"),
           Patch(0.2, 0.6, 0.04, 0.08, 0.5, 0.4, name="box", height_m=0.04))
    rig = rig_for(0.5, 0.4, 0.05, seed=seed, patches=low)
    lowest = {}

    def watch(_t_ns):
        x, y, z = rig.world.tcp_pose()[:3]
        if 0.04 <= y < 0.08:
            lowest["z"] = min(lowest.get("z", 1.0), z)

    rig.clock.add_tick(watch)
    return rig, lowest, Target((0.4, 0.12, 0.0))


def test_travel_to_the_next_target_rises_over_what_stands_between():
    rig, lowest, far = _cell_with_a_box_between(seed=13)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, far, clock=rig.clock)
    assert res.abort is None and res.measurement is not None
    # crossed at the higher end (the 30 mm stand-off) + transit_lift_mm (50 mm), 40 mm above the box
    assert lowest["z"] == pytest.approx(0.03 + CFG.approach.transit_lift_mm * 1e-3, abs=1e-3)
    phases = [(e.phase, e.event) for e in res.events]
    assert phases[0] == ("approach", "enter")


def test_straight_travel_would_have_hit_it():
    # the check that the test above can fail: the same cell with the transit switched off
    rig, lowest, far = _cell_with_a_box_between(seed=13)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG.with_overrides({"approach.transit_lift_mm": 0}), far, clock=rig.clock)
        # the collision: the arm's own limit (protective stop) or the monitor's, whichever is first
        assert res.abort is not None and res.abort.kind in ("protective_stop", "over_force")
        assert res.abort.phase == "approach"
    assert lowest["z"] < 0.04  # the tip was inside the box's outline


def test_transit_height_stays_inside_the_workspace_box():
    rig, lowest, far = _cell_with_a_box_between(seed=14)
    cfg = CFG.with_overrides({"safety.workspace_max_m": [0.9, 0.9, 0.06]})
    with rig:
        res = run_probe(rig.arm, rig.ft, cfg, far, clock=rig.clock)
    assert res.abort is None
    assert lowest["z"] == pytest.approx(0.05, abs=1e-3)  # capped 10 mm below the box top


def test_normal_probe_runs_every_phase_in_order():
    rig = rig_for(0.5, 0.4, 0.05, seed=15)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
    assert res.abort is None
    seq = [(e.phase, e.event) for e in res.events]
    want = [(p, ev) for p in ("approach", "tare", "contact", "preload", "slide", "unload", "retract", "tare")
            for ev in ("enter", "exit")]
    assert seq == want
    stamps = [e.stamp_ns for e in res.events]
    assert stamps == sorted(stamps)


def test_probe_time_limit_aborts_and_retracts():
    # the expected surface 8 mm above the real one: the slow search (5 mm/s) takes 1.6 s longer than
    # planned, past a time limit set 0.5 s above the nominal probe
    rig = rig_for(0.5, 0.4, 0.05, seed=16)
    cfg = CFG.with_overrides({"safety.max_duration_s": CFG.nominal_duration_s() + 0.5})
    high = Target((0.4, 0.0, 0.008))
    with rig:
        res = run_probe(rig.arm, rig.ft, cfg, high, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "timeout"
        assert "max_duration_s" in res.abort.detail
        assert _stopped(rig) and res.abort.retracted
    assert res.measurement is None


def test_tangential_force_limit_aborts_the_drag():
    # mu_k 0.6 at the 10 N preload drags with ~6 N; the limit is set to 4 N
    rig = rig_for(0.8, 0.6, 0.05, seed=17)
    cfg = CFG.with_overrides({"safety.max_tangential_force_n": 4.0})
    with rig:
        res = run_probe(rig.arm, rig.ft, cfg, TARGET, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "over_force" and res.abort.phase == "slide"
        assert "tangential force" in res.abort.detail
        assert _stopped(rig) and not rig.world.in_force_mode and res.abort.retracted


def test_sensor_overload_bits_abort_below_the_force_limits():
    # a 9 N sensor range. At rest Fz reads ~7.9 N (bias plus tool weight); in the drag over a grippy
    # patch (mu_k 1.3) Fx = 2.5 N bias - 13 N friction saturates, far below the 30 N tangential
    # limit: the saturated sample's status bits alone must stop the probe
    from mock_hw.sim import sim_rig
    from simprobe import world_config

    rig = sim_rig(world_config(1.5, 1.3, 0.05), seed=18, ft_range_n=9.0)
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "over_force"
        assert "overload/saturation" in res.abort.detail and res.abort.phase == "slide"
        assert _stopped(rig) and res.abort.retracted


def test_leaving_the_workspace_box_during_a_motion_stops_the_arm_without_retract():
    # an errant command (a user extension's bug, say) sends the arm sideways mid-drag at 0.2 m/s;
    # the box ends 50 mm to the side, the monitor stops the arm at its edge (5 mm tolerance)
    rig = rig_for(0.5, 0.4, 0.05, seed=19)
    cfg = CFG.with_overrides({"safety.workspace_max_m": [0.9, 0.05, 0.9]})
    sent = []

    def status(st):
        if st.phase == "slide" and st.travel_mm > 10.0 and not sent:
            sent.append(True)
            rig.arm.speed_linear((0.0, 0.2, 0.0, 0.0, 0.0, 0.0), 2.0)

    with rig:
        res = run_probe(rig.arm, rig.ft, cfg, TARGET, clock=rig.clock, status_cb=status)
        assert res.abort is not None and res.abort.kind == "workspace" and res.abort.phase == "slide"
        assert not res.abort.retracted  # moving on from outside the box is the operator's call
        assert not rig.world.in_force_mode
        assert _first_cmd_after(rig, "stop_linear", res.abort.stamp_ns) - res.abort.stamp_ns <= PERIOD_NS
        rig.clock.sleep(0.2)  # the stopL deceleration (0.2 m/s at 3 m/s^2: 67 ms)
        assert _stopped(rig)
        y = rig.world.tcp_pose()[1]
        # stopped within the tolerance plus the stop distance (0.2 m/s at 3 m/s^2: 6.7 mm) and a period
        assert 0.055 <= y < 0.055 + 0.0067 + 0.2 * 2 * PERIOD_NS * 1e-9 + 1e-3


def test_the_controller_guard_halting_the_program_is_an_abort_with_no_back_off():
    """The controller's force ceiling (drivers.ur_guard, as SimArm runs it) trips where the client's
    40 N limit does not: here the controller was given a 15 N ceiling (the client's config does not
    set the device's), and a 0.5 mm step in the drag path adds 10 N to the 10 N preload (20 N: under
    the client's limit, over the controller's). The client must stop, record ``controller_guard``
    and not try to move the halted arm. (The arm's own force noise is off: at its 1.5 N the 10 N
    preload's overshoot alone may cross 15 N.)"""
    step = Patch(0.41, 0.6, -0.2, 0.2, 0.5, 0.4, name="step", height_m=0.0005)
    rig = rig_for(0.5, 0.4, 0.05, seed=2, patches=(Patch(0.2, 0.41, -0.2, 0.2, 0.5, 0.4), step),
                  ur_noise_force_n=0.0)
    rig.arm.controller_force_ceiling_n = 15.0
    with rig:
        res = run_probe(rig.arm, rig.ft, CFG, TARGET, clock=rig.clock)
        assert rig.arm.guard_tripped
        assert res.abort is not None and res.abort.kind == "controller_guard" and res.abort.phase == "slide"
        assert "controller_force_ceiling_n" in res.abort.detail
        assert not res.abort.retracted
        assert not rig.world.in_force_mode
        rig.clock.advance_ticks(20)  # the halted program's stop (10 m/s^2 from 5 mm/s) takes < 1 ms
        assert rig.world.is_steady()
        phases = [(e.phase, e.event) for e in res.events]
        assert ("slide", "abort") in phases and ("retract", "enter") not in phases
