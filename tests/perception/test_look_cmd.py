"""``feelit look`` on the mock cell, into a frame folder that ``feelit map build`` integrates; bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.camera import pose_matrix
from feelit.calibrate_cmd import MOCK_T_TOOL_CAMERA
from feelit.cli import main


def test_look_on_the_mock_writes_frames_that_map_build_integrates(tmp_path, mock_calib, capsys):
    frames = tmp_path / "frames"
    assert main(["look", "--camera", "mock:size=160x120,rate=2", "--robot", "mock", "--calib", str(mock_calib),
                 "--segmenter", "segnet", "--frames", "6", "--out", str(frames)]) == 0
    meta = json.loads((frames / "frames.json").read_text())
    assert len(meta["frames"]) == 6 and all("probs" in f for f in meta["frames"])
    for rec in meta["frames"]:
        T = np.asarray(rec["pose"])
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        # camera-to-base: the cameras hover over the table in front of the base (scene centre x = 0.5 m)
        assert 0.3 < T[2, 3] < 1.0 and 0.0 < T[0, 3] < 1.1
    capsys.readouterr()
    assert main(["map", "build", str(frames), "--out", str(tmp_path / "map"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames_used"] == 6 and out["frames_skipped"] == 0 and out["surface_voxels"] > 1000


def test_look_logs_every_frame_with_labels_in_the_class_colours(tmp_path, mock_calib):
    """--log: colour, depth, info, labels (class ids and the figures' class colours) and base -> camera
    on /tf, one of each per captured frame; the logged images are the frames written to the folder."""
    from estimator.map import class_palette
    from logs import open_log

    frames, log = tmp_path / "frames", tmp_path / "look.mcap"
    assert main(["look", "--camera", "mock:size=160x120,rate=2", "--robot", "mock", "--calib", str(mock_calib),
                 "--segmenter", "truth", "--frames", "3", "--labels", "--out", str(frames), "--log", str(log)]) == 0
    with open_log(log) as r:
        topics = r.topics
        for t in ("/camera/color", "/camera/depth", "/camera/info", "/camera/labels", "/camera/labels_color", "/tf"):
            assert topics[t].count == 3, t
        lab = [m.msg for m in r.messages("/camera/labels")][0]
        col = [m.msg for m in r.messages("/camera/labels_color")][0]
        tf = [m.msg for m in r.messages("/tf")][0].transforms[0]
    ids = np.frombuffer(lab.data, np.uint8).reshape(lab.height, lab.width)
    rgb = np.frombuffer(col.data, np.uint8).reshape(col.height, col.width, 3)
    pal = class_palette(8)
    assert np.array_equal(rgb, pal[ids])  # the report's colours, pixel for pixel
    meta = json.loads((frames / "frames.json").read_text())
    T = np.asarray(meta["frames"][0]["pose"])
    assert (tf.frame_id, tf.child_frame_id) == ("base", "camera")
    assert np.allclose(tf.translation, T[:3, 3])  # the pose the map integrates


def test_look_labels_option_writes_label_pngs(tmp_path, mock_calib):
    frames = tmp_path / "frames"
    assert main(["look", "--camera", "mock:size=160x120,rate=2", "--robot", "mock", "--calib", str(mock_calib),
                 "--segmenter", "truth", "--frames", "2", "--labels", "--out", str(frames)]) == 0
    meta = json.loads((frames / "frames.json").read_text())
    assert all("labels" in f for f in meta["frames"])


@pytest.mark.parametrize("argv,names", [
    (["--camera", "mock", "--robot", "ur:10.0.0.9"], "--camera mock --robot mock together"),
    (["--camera", "mock", "--robot", "mock", "--frames", "0"], "--frames must be a positive integer"),
    (["--camera", "mock", "--robot", "mock", "--segmenter", "torch:x.pt"], "unknown segmenter"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, mock_calib, capsys, argv, names):
    assert main(["look", *argv, "--calib", str(mock_calib), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert names in err and err.count("\n") == 1


def test_missing_calibration_is_named(tmp_path, capsys):
    assert main(["look", "--camera", "mock", "--robot", "mock", "--calib", str(tmp_path / "none.toml"),
                 "--out", str(tmp_path / "f")]) == 2
    assert "none.toml: cannot read the camera calibration" in capsys.readouterr().err


@pytest.mark.slow
def test_look_with_a_ur_arm_pairs_frames_with_the_rtde_pose(tmp_path, mock_calib, capsys):
    """The real-arm branch: URArm (ur_rtde) against the mock controller, a frame folder as the camera,
    each frame's pose = the arm's TCP at its receive time times T_tool_camera."""
    pytest.importorskip("rtde_control")
    import os

    from estimator.map.io import FolderWriter
    from mock_hw.ur_controller import MockURController
    from mock_hw.ur_kinematic import KinematicWorld

    rng = np.random.default_rng(0)
    w = FolderWriter(tmp_path / "recorded", ["a"])
    K = np.array([[131.25, 0, 80.0], [0, 131.25, 60.0], [0, 0, 1]])
    for _ in range(30):
        w.add(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), np.full((120, 160), 0.6), K, np.eye(4))
    src = w.close()
    pid = os.getpid()
    host = f"127.{(pid >> 8) & 255}.{pid & 255}.78"
    tcp = (0.45, -0.05, 0.5, np.pi, 0.0, 0.0)  # at rest, pointing down
    with MockURController(host, world=KinematicWorld(start_pose=tcp)):
        assert main(["look", "--camera", f"folder:{src}", "--robot", f"ur:{host}", "--calib", str(mock_calib),
                     "--frames", "4", "--out", str(tmp_path / "out")]) == 0
    meta = json.loads((tmp_path / "out" / "frames.json").read_text())
    assert len(meta["frames"]) == 4
    want = pose_matrix(tcp) @ pose_matrix(MOCK_T_TOOL_CAMERA)
    for rec in meta["frames"]:
        # the arm stands still: every frame's pose is the TCP times the calibration, to float precision
        assert np.allclose(np.asarray(rec["pose"]), want, atol=1e-9)
