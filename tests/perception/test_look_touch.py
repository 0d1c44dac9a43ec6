"""``feelit probe --look --auto K`` on the mock cell: one session that moves the camera through
viewpoints (via ur_rtde), maps, plans, probes the planned touches re-planning after each, saves
the map and reports; replayable from its log. And the session's bad input."""
from __future__ import annotations

import json

from feelit.cli import main

#: a loaded 2-core host: staleness limits at the mock cell's ceiling (1 s of its time), fast view moves
LOADED_HOST = ["--set", "safety.arm_stale_s=1.0", "--set", "safety.overrun_s=1.0", "--set", "safety.ft_stale_s=1.0",
               "--set", "approach.speed_mm_s=250"]


def _look(calib, *extra):
    return ["probe", "--mock", "--look", "--camera", "mock:size=160x120", "--calib", str(calib), *extra]


def test_look_plan_touch_in_one_session(tmp_path, mock_calib, capsys, ur_host):
    from estimator import MaterialTable
    from estimator.map import SemanticMap
    from logs import open_log

    log = tmp_path / "s.mcap"
    rc = main(_look(mock_calib, "--robot", ur_host, "--views", "3", "--auto", "1", "--segmenter", "segnet", "--yes",
                    "--log", str(log), "--mock-speed", "1", *LOADED_HOST))
    out = capsys.readouterr().out
    assert rc == 0, out[-3000:]
    assert "view 3/3" in out and "look: 3 of 3 frames integrated" in out
    assert out.count("plan plan0: expected wrong decisions") == 1 and "quality: ok" in out
    m = tmp_path / "s-map"
    smap = SemanticMap.load(m, MaterialTable.builtin("friction"))
    assert smap.n_frames == 3 and smap.n_touched_voxels > 100
    for png in ("topdown_class.png", "topdown_property.png", "report.png"):
        assert (tmp_path / "s-report" / png).stat().st_size > 10_000
    with open_log(log) as r:
        md, topics = r.metadata(), r.topics
    assert topics["/camera/labels"].count == 3 and topics["/probe/result"].count == 1
    assert topics["/map/touched_voxels"].count == 1
    assert {f"feelit.look.frame.{k}" for k in range(3)} <= set(md)
    res = md["feelit.session_result"]
    # the touch moved the decision somewhere: fewer expected wrong decisions after it than before
    assert float(res["expected_wrong_after"]) < float(res["expected_wrong_before"])
    (tgt,) = json.loads(res["targets"])
    assert tgt["region_id"] == "plan0"
    _replay_rebuilds_the_map(log, capsys)


def _replay_rebuilds_the_map(log, capsys):
    """`feelit replay --check`: the map rebuilt from the logged frames and exact poses has the live
    map's surface voxels and label counts (sha256), the planner chooses the same target on it, and the
    touch applied to it again gives the logged touched-voxel cloud byte for byte. A pose moved by 1 mm
    is caught (on such a map 0.1 mm changed the counts of a few voxels, 1 um none: docs/readme/look.md)."""
    from logs import open_log
    from probe.replay.map_rebuild import recompute_map_rebuild

    assert main(["-v", "replay", "--check", "--no-progress", str(log)]) == 0
    out = capsys.readouterr().out
    rows = {ln.split("  ")[0]: ln for ln in out.splitlines()}
    assert "yes" in rows["map from 3 frames"] and "bit-equal (sha256)" in rows["map from 3 frames"]
    assert "yes" in rows["plan 0"] and "byte-equal" in rows["rebuilt map touch plan0 (probe 0)"]

    class Nudged:
        """The log with frame 0's camera x moved by 1 mm."""

        def __init__(self, r):
            self.r = r

        def metadata(self):
            md = {k: dict(v) for k, v in self.r.metadata().items()}
            pose = json.loads(md["feelit.look.frame.0"]["pose"])
            pose[3] += 1e-3
            md["feelit.look.frame.0"]["pose"] = json.dumps(pose)
            return md

        def __getattr__(self, name):
            return getattr(self.r, name)

    with open_log(log) as r:
        rows = {c.name: c for c in recompute_map_rebuild(Nudged(r), {})}
    assert not rows["map from 3 frames"].equal and "differs" in rows["map from 3 frames"].detail


def test_session_dry_run_and_bad_input(tmp_path, mock_calib, capsys):
    assert main(_look(mock_calib, "--views", "3", "--auto", "2", "--dry-run")) == 0
    out = capsys.readouterr().out
    assert "look: 3 views" in out and "up to 2 touches chosen by the planner" in out and "nothing moved" in out
    cases = [
        (_look(mock_calib, "--views", "3", "--auto", "2", "--at", "0.1,0.1,0"), "--auto K plans the targets"),
        (_look(mock_calib, "--auto", "2"), "--look needs viewpoints"),
        (["probe", "--mock", "--look", "--views", "3", "--auto", "1"], "--look needs the camera"),
        (_look(mock_calib, "--views", "3", "--auto", "0"), "--auto must be a positive"),
        (_look(mock_calib, "--views", "3", "--auto", "1", "--mock-scene", "uniform"), "needs a scene for the camera"),
        (["probe", "--mock", "--auto", "1"], "plans on a map"),
        (["probe", "--mock", "--views", "3", "--at", "0.1,0.1,0"], "viewpoints of --look"),
    ]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, (argv, err)
