"""The contact world, the simulated clocks and the in-process SimArm / SimForceTorqueSensor.

Expected numbers come from the model's closed forms (penalty force F = k * d,
stick length mu_s * Fn / kt, gravity m * g) computed from the config, not from
running the code.
"""
import math
import threading
import time

import numpy as np
import pytest

from drivers.errors import ProtectiveStop
from drivers.types import SafetyMode, WrenchStatus
from mock_hw.clock import ScaledClock, SimClock
from mock_hw.sim import sim_rig
from mock_hw.world import ContactWorld, Patch, WorldConfig

DOWN = (math.pi, 0.0, 0.0)


def run_until(world, cond, max_s=20.0, dt=0.001):
    t_end = world.time_ns + int(max_s * 1e9)
    while not cond():
        assert world.time_ns < t_end, "condition not reached in time"
        world.step(dt)


def loaded_world(cfg=None, fn=10.0, seed=0):
    """A world with the tool pressed onto the surface with ``fn`` newtons in force mode."""
    w = ContactWorld(cfg or WorldConfig(initial_pose=(0.4, 0.0, 0.002, *DOWN)), seed=seed)
    w.force_mode((0, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (0, 0, -fn, 0, 0, 0), (0.1, 0.1, 0.02, 1, 1, 1))
    run_until(w, lambda: w.in_contact)
    w.step(0.5)
    return w


# ---------------------------------------------------------------- clocks
def test_simclock_ticks_and_callbacks_in_order():
    c = SimClock(start_ns=1000, tick_s=0.001)
    seen = []
    c.add_tick(lambda t: seen.append(("a", t)))
    c.add_tick(lambda t: seen.append(("b", t)))
    c.sleep(0.0025)  # rounds up to 3 ticks
    assert c.monotonic_ns() == 1000 + 3_000_000
    assert seen == [("a", 1_001_000), ("b", 1_001_000), ("a", 2_001_000), ("b", 2_001_000),
                    ("a", 3_001_000), ("b", 3_001_000)]
    c.sleep(0)
    c.sleep(-1)
    assert c.monotonic_ns() == 3_001_000


def test_simclock_rejects_bad_tick():
    with pytest.raises(ValueError, match="tick"):
        SimClock(tick_s=0)


def test_scaled_clock_runs_faster_than_real_time():
    c = ScaledClock(factor=20.0)
    t0 = c.monotonic_ns()
    r0 = time.monotonic()
    c.sleep(0.4)  # 20 ms of real time
    assert time.monotonic() - r0 < 0.4  # it did not sleep the simulated duration
    assert c.monotonic_ns() - t0 >= 0.4e9  # but simulated time moved at least that much
    with pytest.raises(ValueError):
        ScaledClock(factor=0)


# ---------------------------------------------------------------- motion
def test_move_linear_reaches_target_within_speed_and_accel_limits():
    w = ContactWorld(seed=0)
    target = (0.5, 0.1, 0.15, *DOWN)
    w.move_linear(target, 0.2, 1.0)
    speeds = []
    run_until(w, w.motion_done, max_s=5)
    assert np.allclose(w.tcp_pose(), target, atol=1e-9)
    w2 = ContactWorld(seed=0)
    w2.move_linear(target, 0.2, 1.0)
    prev = 0.0
    while not w2.motion_done():
        w2.step(0.001)
        s = float(np.linalg.norm(w2.tcp_speed()[:3]))
        speeds.append(s)
        assert abs(s - prev) <= 1.0 * 0.001 + 1e-9  # accel limit, per 1 ms step
        prev = s
    assert max(speeds) == pytest.approx(0.2, abs=1e-9)  # 150 mm: long enough to cruise
    assert w2.is_steady()


def test_speed_linear_with_duration_then_stop():
    w = ContactWorld(seed=0)
    z0 = w.tcp_pose()[2]
    w.speed_linear((0, 0, 0.05, 0, 0, 0), 0.5, duration_s=0.5)
    w.step(0.3)
    assert w.tcp_speed()[2] == pytest.approx(0.05)
    run_until(w, w.is_steady, max_s=2)
    # 0.1 s ramp up (1/2 a t^2 = 2.5 mm), cruise to 0.5 s (20 mm), 0.1 s ramp down (2.5 mm)
    assert w.tcp_pose()[2] - z0 == pytest.approx(0.025, abs=1e-4)


def test_penalty_normal_force_and_force_mode_servo():
    cfg = WorldConfig(initial_pose=(0.4, 0.0, 0.01, *DOWN))
    w = ContactWorld(cfg)
    w.force_mode((0, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (0, 0, -10, 0, 0, 0), (0.1, 0.1, 0.02, 1, 1, 1))
    w.step(0.1)
    assert w.tcp_speed()[2] == pytest.approx(-0.02)  # free space: compliant axis moves at its speed limit
    run_until(w, lambda: w.in_contact, max_s=2)
    w.step(0.5)
    f = w.contact_wrench()
    assert f[2] == pytest.approx(10.0, rel=1e-6)
    # penetration = F / k
    assert -w.tcp_pose()[2] == pytest.approx(10.0 / cfg.normal_stiffness_n_m, rel=1e-6)
    assert w.in_force_mode
    w.force_mode_stop()
    assert not w.in_force_mode


def test_stick_slip_static_peak_then_kinetic_plateau():
    patch = Patch(-1, 1, -1, 1, static_mu=0.6, kinetic_mu=0.45, name="rubber")
    cfg = WorldConfig(patches=(patch,), initial_pose=(0.4, 0.0, 0.002, *DOWN))
    w = loaded_world(cfg, fn=10.0)
    x0 = w.tcp_pose()[0]
    w.speed_linear((0.01, 0, 0, 0, 0, 0), 2.0)
    xs, ft, fn = [], [], []
    for _ in range(2000):
        w.step(0.001)
        f = w.contact_wrench()
        xs.append(w.tcp_pose()[0] - x0)
        ft.append(-f[0])
        fn.append(f[2])
    xs, ft, fn = map(np.array, (xs, ft, fn))
    assert np.allclose(fn, 10.0, atol=1e-6)  # force mode holds Fn while dragging
    i = int(np.argmax(ft))
    # static peak = mu_s * Fn reached after mu_s * Fn / kt of travel
    assert ft[i] == pytest.approx(0.6 * 10.0, rel=0.01)
    assert xs[i] == pytest.approx(0.6 * 10.0 / cfg.tangential_stiffness_n_m, abs=2e-5)
    # stick ramp is linear in travel with slope kt
    ramp = slice(i // 4, 3 * i // 4)
    assert np.polyfit(xs[ramp], ft[ramp], 1)[0] == pytest.approx(cfg.tangential_stiffness_n_m, rel=0.01)
    assert np.allclose(ft[i + 2:], 0.45 * 10.0, rtol=1e-6)  # kinetic plateau
    assert np.all(np.abs(w.contact_wrench()[1]) < 1e-9)  # no force across the drag direction


def test_sliding_contact_resticks_when_tool_stops():
    w = loaded_world()
    w.speed_linear((0.01, 0, 0, 0, 0, 0), 2.0)
    w.step(1.5)
    assert w.sliding
    w.stop_linear(2.0)
    run_until(w, w.is_steady, max_s=1)
    assert not w.sliding
    # default material mu_k 0.4: the spring keeps the kinetic force when it re-sticks
    assert -w.contact_wrench()[0] == pytest.approx(0.4 * 10.0, rel=0.02)


def test_patches_and_truth_lookup():
    p = Patch(0.0, 0.1, 0.0, 0.1, 0.8, 0.7, name="a")
    w = ContactWorld(WorldConfig(patches=(p,)))
    assert w.patch_at(0.05, 0.05) is p
    assert w.patch_at(0.2, 0.05) is None
    assert w.friction_at(0.2, 0.0) == (0.5, 0.4)
    with pytest.raises(ValueError, match="kinetic"):
        Patch(0, 1, 0, 1, static_mu=0.3, kinetic_mu=0.5)


def test_move_until_contact_stops_on_contact():
    w = ContactWorld(WorldConfig(initial_pose=(0.4, 0.0, 0.005, *DOWN)))
    w.move_until_contact((0, 0, -0.01, 0, 0, 0), 0.5)
    run_until(w, w.motion_done, max_s=3)
    assert w.contact_detected and w.in_contact
    cfg = w.config
    # detected at 5 N while moving at 10 mm/s: the damping share (c * v) goes when it stops
    assert cfg.contact_detect_force_n - cfg.normal_damping_n_s_m * 0.01 <= w.contact_wrench()[2] < 6.0


def test_protective_stop_on_excessive_force_ignores_motion_until_cleared():
    w = ContactWorld(WorldConfig(initial_pose=(0.4, 0.0, 0.002, *DOWN)))
    w.force_mode((0, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (0, 0, -300, 0, 0, 0), (0.1, 0.1, 0.05, 1, 1, 1))
    run_until(w, lambda: w.safety_mode() == SafetyMode.PROTECTIVE_STOP, max_s=2)
    assert not w.in_force_mode
    assert np.all(w.tcp_speed() == 0)
    assert "above 150 N" in w.protective_stop_reason
    pose = w.tcp_pose()
    assert w.move_linear((0.4, 0, 0.1, *DOWN), 0.1, 1.0) is False
    w.step(0.2)
    assert np.array_equal(w.tcp_pose(), pose)
    w.clear_protective_stop()
    assert w.move_linear((0.4, 0, 0.1, *DOWN), 0.1, 1.0) is True
    run_until(w, w.motion_done, max_s=3)
    assert w.tcp_pose()[2] == pytest.approx(0.1)


def test_sensor_bias_gravity_noise_and_drift():
    cfg = WorldConfig(ft_noise_force_n=0.5, ft_drift_per_s=(0.1, 0, 0, 0, 0, 0))
    w = ContactWorld(cfg, seed=3)
    samples = []
    for _ in range(4000):
        w.step(0.001)
        samples.append(w.ft_wrench())
    s = np.array(samples)
    # tool pointing down: base gravity (0, 0, -m g) is +z in the sensor frame
    expect_fz = cfg.ft_bias[2] + cfg.tool_mass_kg * cfg.gravity_m_s2
    assert s[:, 2].mean() == pytest.approx(expect_fz, abs=0.05)  # 5 sigma of a 4000-sample mean is 0.04 N
    assert s[:, 1].std() == pytest.approx(0.5, rel=0.05)
    t = np.arange(1, 4001) * 1e-3
    assert np.polyfit(t, s[:, 0], 1)[0] == pytest.approx(0.1, abs=0.02)  # drift slope; sd of fit ~0.007


def test_builtin_sensor_zero_and_payload():
    w = ContactWorld(WorldConfig(ur_noise_force_n=0.0, ur_noise_torque_nm=0.0))
    assert w.ur_tcp_wrench()[2] == pytest.approx(w.config.ur_bias[2])
    w.zero_ft()
    assert np.allclose(w.ur_tcp_wrench(), 0)
    w.set_payload(0.0)  # declares no tool: the arm now feels the tool's weight
    assert w.ur_tcp_wrench()[2] == pytest.approx(-w.config.tool_mass_kg * 9.81)


def test_deterministic_for_a_seed():
    def trace(seed):
        w = loaded_world(seed=seed)
        w.speed_linear((0.01, 0, 0, 0, 0, 0), 1.0)
        out = []
        for _ in range(300):
            w.step(0.001)
            out.append(np.concatenate([w.ft_wrench(), w.ur_tcp_wrench(), w.tcp_pose()]))
        return np.array(out)

    assert np.array_equal(trace(7), trace(7))
    assert not np.array_equal(trace(7), trace(8))


def test_thread_safe_under_concurrent_use():
    w = ContactWorld(WorldConfig(initial_pose=(0.4, 0.0, 0.002, *DOWN)))
    w.force_mode((0, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (0, 0, -10, 0, 0, 0), (0.1, 0.1, 0.02, 1, 1, 1))
    errors = []
    stop = threading.Event()

    def reader():
        try:
            while not stop.is_set():
                assert w.ft_wrench().shape == (6,)
                assert w.tcp_pose().shape == (6,)
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)

    ts = [threading.Thread(target=reader) for _ in range(3)]
    for t in ts:
        t.start()
    for k in range(1, 301):
        w.advance_to(k * 1_000_000)
    stop.set()
    for t in ts:
        t.join()
    assert not errors
    assert w.time_ns == 300_000_000


def test_advance_to_substeps_and_ignores_the_past():
    w = ContactWorld(WorldConfig(substep_s=0.001))
    w.speed_linear((0.1, 0, 0, 0, 0, 0), 5.0)
    w.advance_to(10_500_000)
    assert w.time_ns == 10_500_000
    w.advance_to(5_000_000)
    assert w.time_ns == 10_500_000


# ---------------------------------------------------------------- SimArm / SimForceTorqueSensor
def test_sim_rig_rates_staleness_and_protective_stop():
    rig = sim_rig(WorldConfig(initial_pose=(0.4, 0.0, 0.05, *DOWN)), seed=1)
    with rig:
        ft_sub = rig.ft.subscribe()
        arm_sub = rig.arm.subscribe()
        rig.clock.sleep(0.1)
        assert len(ft_sub.drain()) == 100  # 1 kHz
        states = arm_sub.drain()
        assert len(states) == 50  # 500 Hz
        assert all(b.host_ns - a.host_ns == 2_000_000 for a, b in zip(states, states[1:]))
        stale = []
        rig.ft.add_stale_callback(stale.append)
        rig.ft.silence()
        rig.clock.sleep(0.025)
        assert rig.ft.is_stale and stale == [True]
        rig.ft.resume()
        rig.clock.sleep(0.002)
        assert not rig.ft.is_stale and stale == [True, False]
        rig.arm.move_linear((0.4, 0.0, 0.03, *DOWN), 0.05, 0.5)
        assert rig.arm.state().tcp_pose[2] == pytest.approx(0.03)
        rig.world.trigger_protective_stop("test")
        with pytest.raises(ProtectiveStop):
            rig.arm.speed_linear((0, 0, -0.01, 0, 0, 0), 0.5)
        rig.arm.stop()  # safe at any time
        bias = rig.ft.tare(50)
        assert len(bias) == 6


def test_sim_sensor_flags_saturation():
    rig = sim_rig(WorldConfig(initial_pose=(0.4, 0.0, 0.002, *DOWN), protective_stop_force_n=1000), seed=1)
    rig.ft._range[:] = 20.0  # a small sensor
    with rig:
        rig.arm.force_mode((0, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0), (0, 0, -40, 0, 0, 0), (0.1, 0.1, 0.02, 1, 1, 1))
        rig.clock.sleep(0.5)
        s = rig.ft.latest()
        assert s.status & WrenchStatus.SATURATED and s.status & WrenchStatus.OVERLOAD_FZ
        assert abs(s.force_n[2]) == pytest.approx(20.0)


def test_force_mode_in_a_rotated_task_frame():
    # task frame z pointing down (tool frame style): pushing +10 N along it is pushing into the table
    w = ContactWorld(WorldConfig(initial_pose=(0.4, 0.0, 0.003, *DOWN)))
    w.force_mode((0.4, 0, 0, *DOWN), (0, 0, 1, 0, 0, 0), (0, 0, 10, 0, 0, 0), (0.1, 0.1, 0.02, 1, 1, 1))
    run_until(w, lambda: w.in_contact, max_s=2)
    w.step(0.5)
    assert w.contact_wrench()[2] == pytest.approx(10.0, rel=1e-6)
    # non-compliant axes follow the commanded speedL (task x = base x, task y = -base y)
    w.speed_linear((0.0, 0.01, 0, 0, 0, 0), 1.0)
    w.step(0.5)
    assert w.tcp_speed()[1] == pytest.approx(0.01)
    assert w.contact_wrench()[1] < 0  # friction against the motion
    assert w.contact_wrench()[2] == pytest.approx(10.0, abs=0.05)


def test_joint_stand_in_is_smooth_and_deterministic():
    w = ContactWorld()
    q0 = w.joint_positions()
    w.speed_linear((0.01, 0, 0, 0, 0, 0), 1.0)
    w.step(0.01)
    q1 = w.joint_positions()
    assert np.all(np.abs(q1 - q0) < 1e-3) and not np.array_equal(q0, q1)
    assert np.array_equal(ContactWorld().joint_positions(), q0)


def test_the_worlds_quaternions_agree_with_scipy():
    """The world's plain-float rotation arithmetic (what a turning moveL runs every sub-step) against
    scipy's Rotation: products, rotation vectors (angle in [0, pi]) and matrices to 1e-12."""
    from scipy.spatial.transform import Rotation

    from mock_hw.world import _q_from_rotvec, _q_mul, _q_to_matrix, _q_to_rotvec

    rng = np.random.default_rng(0)
    for _ in range(300):
        a, b = rng.normal(size=3) * rng.uniform(0, 1.5), rng.normal(size=3)
        ref = Rotation.from_rotvec(a) * Rotation.from_rotvec(b)
        q = _q_mul(_q_from_rotvec(a), _q_from_rotvec(b))
        np.testing.assert_allclose(_q_to_rotvec(q), ref.as_rotvec(), atol=1e-12)
        np.testing.assert_allclose(_q_to_matrix(q), ref.as_matrix(), atol=1e-12)
    for v in [(1e-9, 0.0, 0.0), (0.0, 0.0, 0.0), (np.pi, 0.0, 0.0), (0.0, -2.519, -0.077)]:
        np.testing.assert_allclose(_q_to_rotvec(_q_from_rotvec(v)), Rotation.from_rotvec(v).as_rotvec(), atol=1e-15)


def test_a_turning_move_ends_at_the_commanded_pose():
    from mock_hw.world import ContactWorld

    w = ContactWorld()
    target = (0.628, 0.064, 0.636, 0.0, -2.519, -0.077)
    w.move_linear(target, 0.25, 1.0)
    w.step(6.0)
    np.testing.assert_allclose(w.tcp_pose(), target, atol=1e-9)
    assert w.motion_done()
