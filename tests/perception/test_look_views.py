"""``feelit look --views``: viewpoints over the table (generated or from a file, workspace-checked),
the mock arm moved through them via ur_rtde under the probe's monitor, a frame at rest at each,
integrated into a map with ``T_base_tool(t_frame) @ T_tool_camera``; everything in the session log."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drivers.camera import pose_matrix
from feelit.calibrate_cmd import MOCK_T_TOOL_CAMERA
from feelit.cli import main

#: the mock cell shares a loaded 2-core host with the rest of the suite: the staleness limits at the
#: mock cell's ceiling (1 s of the cell's time, safety.mock_cell), the views crossed at the top speed
LOADED_HOST = ["--set", "safety.arm_stale_s=1.0", "--set", "safety.overrun_s=1.0", "--set", "safety.ft_stale_s=1.0",
               "--set", "approach.speed_mm_s=250"]


def test_generated_views_look_at_their_points_from_the_asked_distance_and_tilt():
    from feelit.look_session import generate_views

    T_tc = pose_matrix(MOCK_T_TOOL_CAMERA)
    views = generate_views((-0.4, -0.3, 0.4, 0.3), 0.02, T_tc, 6, distance_m=0.7, tilt_deg=30.0)
    assert len(views) == 6
    for v in views:
        eye, z_axis = v.T_base_camera[:3, 3], v.T_base_camera[:3, 2]
        to = np.asarray(v.target_m) - eye
        assert np.linalg.norm(to) == pytest.approx(0.7, abs=1e-12)
        assert np.allclose(z_axis, to / np.linalg.norm(to), atol=1e-12)  # the optical axis hits the point
        assert math.degrees(math.acos(-z_axis[2])) == pytest.approx(30.0, abs=1e-9)
        assert -0.4 < v.target_m[0] < 0.4 and -0.3 < v.target_m[1] < 0.3 and v.target_m[2] == 0.02
        # the TCP pose puts the camera there through the mounting
        assert np.allclose(v.T_base_tool @ T_tc, v.T_base_camera, atol=1e-12)
    # spread over the table: the look-at points go round its centre on an ellipse of the region's proportions
    az = sorted(math.atan2(v.target_m[1] / 0.3, v.target_m[0] / 0.4) for v in views)
    assert np.allclose(np.diff(az), 2 * math.pi / 6, atol=1e-9)


def test_dry_run_prints_the_views_and_a_view_outside_the_box_is_refused(mock_calib, capsys):
    assert main(["look", "--camera", "mock", "--robot", "mock", "--calib", str(mock_calib), "--views", "5",
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    rows = [ln for ln in out.splitlines() if ln[:1].isdigit() and "[" in ln[:8]]
    assert len(rows) == 5 and "nothing moved" in out
    # a box lower than the views' TCP heights (0.6 m)
    assert main(["look", "--camera", "mock", "--robot", "mock", "--calib", str(mock_calib), "--views", "5", "--dry-run",
                 "--workspace=-0.9,-0.9,-0.1,0.9,0.9,0.5"]) == 2
    err = capsys.readouterr().err
    assert "view 0: TCP" in err and "outside the workspace box" in err and err.count("\n") == 1


def test_views_file(tmp_path, mock_calib, capsys):
    f = tmp_path / "views.toml"
    f.write_text("[[view]]\ntcp_pose = [0.3, -0.4, 0.6, 2.4, 0.3, 0.1]\n\n"
                 "[[view]]\neye_m = [0.1, 0.45, 0.6]\ntarget_m = [0.0, 0.0, 0.0]\n")
    from feelit.look_session import load_views

    v0, v1 = load_views(f, pose_matrix(MOCK_T_TOOL_CAMERA))
    assert np.allclose(v0.T_base_tool, pose_matrix((0.3, -0.4, 0.6, 2.4, 0.3, 0.1)))
    assert np.allclose(v1.T_base_camera[:3, 3], (0.1, 0.45, 0.6))
    assert main(["look", "--camera", "mock", "--robot", "mock", "--calib", str(mock_calib), "--views-file", str(f),
                 "--dry-run"]) == 0
    assert "2 views (file" in capsys.readouterr().out
    f.write_text("[[view]]\ntcp_pose = [0.3, -0.4]\n")
    assert main(["look", "--camera", "mock", "--robot", "mock", "--calib", str(mock_calib), "--views-file", str(f),
                 "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "view #1: tcp_pose must be 6 finite numbers" in err and str(f) in err


def test_look_moves_the_mock_arm_through_the_views_and_maps_the_table(tmp_path, mock_calib, capsys, ur_host):
    from estimator import MaterialTable
    from estimator.map import SemanticMap
    from logs import open_log
    from mock_hw.scene import TableScene, evaluate_map, read_scene_record

    m, log = tmp_path / "map", tmp_path / "look.mcap"
    assert main(["look", "--camera", "mock:size=160x120", "--robot", f"mock:{ur_host}", "--calib", str(mock_calib),
                 "--views", "4", "--segmenter", "truth", "--yes", "--map-out", str(m), "--log", str(log), "--mock-speed", "1",
                 *LOADED_HOST]) == 0, capsys.readouterr()
    out = capsys.readouterr().out
    assert "view 4/4" in out and f"map:    {m}" in out
    table = MaterialTable.builtin("friction")
    smap = SemanticMap.load(m, table)
    assert smap.n_frames == 4
    # the true labels put where the poses say: the map's class agrees with the demo table's truth on
    # nearly every surface voxel (wrong poses do not: a 3 cm / 4 deg mounting error gives 0.23, docs/camera.md);
    # 0.9 leaves room for the voxels on patch edges and box sides
    ev = evaluate_map(TableScene(table, seed=0), smap)
    assert ev.n_voxels > 3000 and ev.vision_accuracy > 0.9, (ev.n_voxels, ev.vision_accuracy)
    assert read_scene_record(m)["seed"] == 0  # the table it was made from, for `feelit probe --mock --map`
    with open_log(log) as r:
        topics, md = r.topics, r.metadata()
        for t in ("/camera/color", "/camera/depth", "/camera/info", "/camera/labels"):
            assert topics[t].count == 4, t
        # header stamps (the frames are logged after the moves: their log times are lifted to then)
        tfs = [x.msg.transforms[0] for x in r.messages("/tf")]
        cams = [tf for tf in tfs if tf.child_frame_id == "camera"]
        tools = [tf for tf in tfs if tf.child_frame_id == "tool0"]
        views = [x.msg for x in r.messages("/probe/events") if x.msg.phase == "view" and x.msg.event == "enter"]
        names = {a.name for a in r.attachments()}
    assert len(views) == 4 and len(cams) == 4
    assert json.loads(md["look"]["tcp_poses"]) and md["segmenter"]["class"] == "TruthSegmenter"
    assert "camera.toml" in names and md["camera_calibration"]["T_tool_camera"]
    # each logged camera pose is the arm's logged TCP pose at rest times the calibration's mounting
    from scipy.spatial.transform import Rotation

    T_tc = pose_matrix(MOCK_T_TOOL_CAMERA)
    t_tool = np.array([tf.stamp_ns for tf in tools])
    for tf in cams:
        st = tools[int(np.argmin(np.abs(t_tool - tf.stamp_ns)))]
        T_bt = np.eye(4)
        T_bt[:3, :3] = Rotation.from_quat(st.rotation).as_matrix()
        T_bt[:3, 3] = st.translation
        T = T_bt @ T_tc
        assert np.allclose(tf.translation, T[:3, 3], atol=1e-5)  # at rest: the arm stands still to 1e-5 m
    # the map rebuilt from the log: the same surface voxels and label counts, bit for bit
    capsys.readouterr()
    assert main(["-v", "replay", "--check", "--no-progress", str(log)]) == 0
    row = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("map from 4 frames")]
    assert row and "yes" in row[0] and "bit-equal (sha256)" in row[0]
