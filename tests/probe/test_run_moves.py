"""probe.routine.run_moves, the guarded moves of ``feelit look``, on the simulated cell (simulated clock):
every pose reached and dwelt at, and the probe's monitor stopping a move that hits something or leaves
the workspace box, with no back-off."""
from __future__ import annotations

import math

import numpy as np

from mock_hw.sim import sim_rig
from mock_hw.world import Patch, WorldConfig
from probe.config import ProbeConfig
from probe.routine import MOVES_EVENT_ID, run_moves

DOWN = (math.pi, 0.0, 0.0)
CFG = ProbeConfig()
#: camera-like poses: high above the table, the tool turned away from straight down
POSES = [(0.5, -0.2, 0.5, 2.6, 0.0, 0.3), (0.3, 0.25, 0.55, 2.4, 0.6, -0.2), (0.45, 0.0, 0.45, *DOWN)]


def _rig(**kw):
    return sim_rig(WorldConfig(initial_pose=(0.4, 0.0, 0.3, *DOWN), **kw), seed=4)


def _stopped(rig):
    return rig.world.is_steady() and max(abs(v) for v in rig.world.tcp_speed()) == 0.0


def test_every_pose_is_reached_and_dwelt_at():
    rig = _rig()
    calls = []

    def dwell(k, t_rest):
        calls.append((k, t_rest, rig.clock.monotonic_ns()))
        return rig.clock.monotonic_ns() >= t_rest + 200_000_000  # 0.2 s at rest, on the monitor's ticks

    with rig:
        res = run_moves(rig.arm, rig.ft, CFG, POSES, dwell=dwell, clock=rig.clock)
        assert res.abort is None and len(res.reached) == 3
        np.testing.assert_allclose(rig.world.tcp_pose(), POSES[-1], atol=1e-4)
    for k, (t_rest, t_leave) in enumerate(res.reached):
        assert t_leave - t_rest >= 200_000_000
        assert {c[0] for c in calls if c[1] == t_rest} == {k}
    # the dwell callback is polled once a control period (2 ms), never blocking the monitor
    gaps = np.diff([c[2] for c in calls if c[0] == 0])
    assert gaps.max() <= 2 * int(CFG.safety.control_period_s * 1e9)
    assert [e.phase for e in res.events if e.event == "enter"] == ["view"] * 3


def test_a_move_that_hits_something_stops_at_once_without_back_off():
    # a block in the way of the first move: the tool climbs from (0.4, 0, 0.3) to (0.5, -0.2, 0.5) and meets
    # the block's side at x 0.46, z 0.42, 3 mm below its top (the world's penalty contact: 60 N at once)
    rig = _rig(patches=(Patch(0.46, 0.6, -0.4, 0.2, 0.5, 0.4, name="block", height_m=0.423),))
    with rig:
        res = run_moves(rig.arm, rig.ft, CFG, POSES, clock=rig.clock)
        assert res.abort is not None and res.abort.kind == "over_force" and res.abort.phase == "view"
        assert not res.abort.retracted and res.reached == ()
        rig.clock.sleep(0.2)
        assert _stopped(rig)
        # stopped within a few mm of the block's face, before the controller's own 150 N protective stop
        assert rig.world.tcp_pose()[0] < 0.46 + 0.01
        assert not rig.world.protective_stop_reason


def test_leaving_the_workspace_box_stops_the_move():
    cfg = CFG.with_overrides({"safety.workspace_max_m": [0.9, 0.1, 0.9]})
    rig = _rig()
    with rig:
        res = run_moves(rig.arm, rig.ft, cfg, POSES, clock=rig.clock)  # POSES[1] has y = 0.25
        assert res.abort is not None and res.abort.kind == "workspace" and len(res.reached) == 1
        rig.clock.sleep(0.2)
        assert _stopped(rig)
        assert rig.world.tcp_pose()[1] < 0.1 + 0.005 + 0.01  # the box's 5 mm tolerance, plus the stopL


def test_events_carry_the_moves_id_and_bad_poses_are_refused():
    rig = _rig()

    class Log:
        def __init__(self):
            self.msgs = []

        def write(self, topic, msg, t):
            self.msgs.append((topic, msg))

    log = Log()
    with rig:
        run_moves(rig.arm, rig.ft, CFG, POSES[:1], clock=rig.clock, log=log)
        try:
            run_moves(rig.arm, rig.ft, CFG, [(0.4, 0.0)], clock=rig.clock)
        except ValueError as e:
            assert "view 0: expected 6 finite numbers" in str(e)
        else:
            raise AssertionError("a 2-number pose was accepted")
    assert log.msgs and all(m.probe_id == MOVES_EVENT_ID for _, m in log.msgs)
