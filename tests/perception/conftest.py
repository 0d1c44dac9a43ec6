"""Shared fixtures of the perception tests: the mock calibration views (rendered once per session)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from perception_helpers import BOARD_CENTER, SPEC, T_TOOL_CAMERA, _T

from perception.handeye import view_poses


@pytest.fixture(scope="session")
def mock_views():
    from estimator import MaterialTable
    from mock_hw.camera import MockCamera, board_on_table
    from mock_hw.scene import Camera as SceneCamera, TableScene

    scene = TableScene(MaterialTable.friction_rubber(), seed=0, center_xy_m=(0.5, 0.0))
    board = board_on_table(SPEC.image(px_per_m=4000), *SPEC.size_m, (0.5, 0.0))
    # 4 grey levels of sensor noise (the scene's own colour noise is 3): corners then scatter
    # about 0.15 px RMS, the order a real 320x240-640x480 camera shows
    board = dataclasses.replace(board, noise_grey=4.0)
    # the generated poses use a nominal mounting 1 cm / 3 deg off the truth, as a CAD guess would be
    nominal = T_TOOL_CAMERA @ _T([3, 0, 0], [0.01, 0, 0])
    poses = view_poses(BOARD_CENTER, nominal, 15, distance_m=0.45, seed=3)
    cam = MockCamera(scene, lambda: np.eye(4), T_TOOL_CAMERA, board=board, rate_hz=0,
                     camera=SceneCamera.default(320, 240))
    with cam:
        frames = cam.frames_at(poses)
    for f, P in zip(frames, poses):
        assert np.allclose(cam.truth(f.seq).T_base_tool, P)  # each frame was rendered from its own pose
    return [(f.color, P) for f, P in zip(frames, poses)], frames[0].intrinsics


@pytest.fixture()
def mock_calib(tmp_path):
    """``camera.toml`` of the mock's true mounting, as a perfect calibration would give it (the
    calibration itself: test_calibrate_cmd.py), with the mock camera's intrinsics at 160x120."""
    from drivers.camera import Intrinsics, pose_matrix
    from feelit.calibrate_cmd import MOCK_T_TOOL_CAMERA
    from perception.calib_file import CameraCalibration, write_calibration

    residuals = {"reprojection_px": 0.2, "board_consistency_mm": 0.5, "board_consistency_deg": 0.1,
                 "method_spread_mm": 0.2, "method_spread_deg": 0.02}
    f = 525.0 * 160 / 640
    cal = CameraCalibration(Intrinsics(f, f, 80.0, 60.0, 160, 120), pose_matrix(MOCK_T_TOOL_CAMERA),
                            residuals=residuals, n_views=15)
    return write_calibration(tmp_path / "camera.toml", cal)
