"""The look half's wiring: camera frames + arm poses + hand-eye + segmenter -> semantic-map frames.

:func:`capture_frames` takes any :class:`drivers.camera.Camera`, a pose source
``pose_at(t_ns) -> T_base_tool`` (4x4, the TCP in the robot base frame, m, at host
monotonic time ``t_ns``; :class:`PoseHistory` interpolates an arm's state stream),
``T_tool_camera`` (from ``camera.toml``) and a :class:`perception.segment.Segmenter`,
and returns :class:`estimator.map.Frame` s whose pose is **camera-to-base**
(``T_base_tool(t_frame) @ T_tool_camera``), depth registered to colour in metres,
intrinsics the colour stream's, and semantics the segmenter's probabilities at the depth
resolution in the table's class order. The map's world frame is then the robot base, so
a map point is directly a probe target.

``feelit look`` (registered in :mod:`feelit.look_session`) captures such frames into a frame folder
for ``feelit map build`` when the operator moves the arm (:func:`freedrive_cmd`), or moves the arm
through viewpoints itself.

Also here (the only package allowed to import both ``drivers`` backends and ``mock_hw``):
:func:`open_any_camera` (``mock[:rate=HZ,size=WxH,seed=N]`` besides
``drivers.spec.open_camera``'s specs) and :class:`SegNetSegmenter`, the mock network
stand-in (``mock_hw.segnet.SegNet``) behind the :class:`~perception.segment.Segmenter`
interface.
"""
from __future__ import annotations

import argparse
import bisect
import logging
import threading
from typing import Any, Callable, Sequence

import numpy as np

from drivers.camera import Camera, CameraFrame, pose_matrix
from perception.segment import Segmenter

__all__ = ["PoseHistory", "SegNetSegmenter", "TruthSegmenter", "capture_frames", "frame_for_map", "open_any_camera",
           "freedrive_cmd"]

log = logging.getLogger(__name__)

PoseAt = Callable[[int], np.ndarray]


class PoseHistory:
    """Base->tool poses by host time, interpolated: linear in position, slerp in rotation.

    Feed it ``(host_ns, pose)`` samples (:meth:`add`; a UR pose or a 4x4), e.g. every
    ``ArmState`` of an arm's subscription (:meth:`follow` runs that in a thread). A
    query outside the recorded span by more than ``max_extrapolation_ns`` is a
    ``ValueError`` (a frame whose arm pose is unknown must not reach the map).
    """

    def __init__(self, max_samples: int = 50_000, max_extrapolation_ns: int = 20_000_000) -> None:
        self._t: list[int] = []
        self._p: list[np.ndarray] = []
        self._lock = threading.Lock()
        self.max_samples = int(max_samples)
        self.max_extrapolation_ns = int(max_extrapolation_ns)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def add(self, t_ns: int, pose: Any) -> None:
        T = pose_matrix(pose)
        with self._lock:
            if self._t and t_ns <= self._t[-1]:
                return  # samples arrive in order; a repeat of the last stamp adds nothing
            self._t.append(int(t_ns))
            self._p.append(T)
            if len(self._t) > self.max_samples:
                drop = len(self._t) - self.max_samples
                del self._t[:drop], self._p[:drop]

    def __len__(self) -> int:
        return len(self._t)

    def __call__(self, t_ns: int) -> np.ndarray:
        from scipy.spatial.transform import Rotation, Slerp

        with self._lock:
            if not self._t:
                raise ValueError("no arm pose recorded yet")
            i = bisect.bisect_left(self._t, t_ns)
            if i == 0 or i == len(self._t):
                j = 0 if i == 0 else len(self._t) - 1
                if abs(self._t[j] - t_ns) > self.max_extrapolation_ns:
                    raise ValueError(f"no arm pose near t = {t_ns} ns (recorded {self._t[0]}..{self._t[-1]} ns)")
                return self._p[j].copy()
            t0, t1 = self._t[i - 1], self._t[i]
            P0, P1 = self._p[i - 1], self._p[i]
        a = (t_ns - t0) / (t1 - t0)
        out = np.eye(4)
        out[:3, 3] = (1 - a) * P0[:3, 3] + a * P1[:3, 3]
        out[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([P0[:3, :3], P1[:3, :3]])))(a).as_matrix()
        return out

    def follow(self, arm: Any) -> "PoseHistory":
        """Record ``arm``'s state stream (host_ns, tcp_pose) in a background thread until :meth:`stop`."""
        sub = arm.subscribe(maxsize=10_000)

        def run() -> None:
            with sub:
                while not self._stop.is_set():
                    s = sub.get(timeout=0.1)
                    if s is not None:
                        self.add(s.host_ns, s.tcp_pose)

        self._thread = threading.Thread(target=run, name="pose-history", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def frame_for_map(frame: CameraFrame, T_base_tool: np.ndarray, T_tool_camera: np.ndarray,
                  segmenter: Segmenter | None, name: str = "") -> Any:
    """One camera frame as an ``estimator.map.Frame`` with a camera-to-base pose."""
    from estimator.map import Frame

    H, W = frame.depth_m.shape
    sem = None if segmenter is None else segmenter.predict_probs(frame.color, out_size=(W, H))
    pose = np.asarray(T_base_tool, dtype=np.float64) @ np.asarray(T_tool_camera, dtype=np.float64)
    return Frame(color=frame.color, depth=frame.depth_m, intrinsics=frame.intrinsics.matrix(), pose=pose,
                 semantics=sem, name=name or f"frame {frame.seq}")


def capture_frames(camera: Camera, pose_at: PoseAt, T_tool_camera: np.ndarray, segmenter: Segmenter | None,
                   n: int, *, timeout_s: float = 5.0, every: int = 1, latency_s: float = 0.0,
                   on_frame: Any = None) -> list[Any]:
    """The next ``n`` frames (every ``every``-th) of an open camera as map frames.

    The arm pose of a frame is ``pose_at(frame.host_ns - latency_s)``: the host receive time
    (on the same clock as the arm's state stamps: both drivers stamp with their ``Clock``)
    less the camera's exposure-to-receipt latency (tens of ms for a USB camera; at 0.1 m/s
    every 10 ms unaccounted for is a 1 mm pose error, so measure it or move slowly).
    Frames lost in the camera's queue show in ``camera.health().drops``. ``on_frame(camera_frame,
    map_frame)`` is called for every kept frame (e.g. :func:`log_frame`).
    """
    if n < 1 or every < 1:
        raise ValueError(f"n and every must be positive, got n={n}, every={every}")
    if not (0.0 <= latency_s < 1.0):
        raise ValueError(f"latency_s must be in [0, 1) s, got {latency_s}")
    lat_ns = int(round(latency_s * 1e9))
    out = []
    with camera.subscribe(maxsize=max(4, 2 * every)) as sub:
        k = 0
        while len(out) < n:
            f = sub.get(timeout=timeout_s)
            if f is None:
                from drivers.errors import DeviceTimeout

                if camera.error is not None:
                    raise camera.error
                raise DeviceTimeout(f"no camera frame within {timeout_s} s ({len(out)} of {n} captured)")
            k += 1
            if (k - 1) % every:
                continue
            mf = frame_for_map(f, pose_at(f.host_ns - lat_ns), T_tool_camera, segmenter)
            if on_frame is not None:
                on_frame(f, mf)
            out.append(mf)
    return out


def camera_messages(stamp_ns: int, color: np.ndarray, depth_m: np.ndarray, K: Any, pose: Any,
                    labels: np.ndarray | None, class_names: Sequence[str], parent_frame: str = "base"
                    ) -> list[tuple[str, Any]]:
    """One camera frame as session-log messages: ``/camera/color`` (rgb8), ``/camera/depth`` (32FC1, m),
    ``/camera/info``, ``/camera/labels`` (mono8 class ids in the table's order, 255 = none) and
    ``/camera/labels_color`` (rgb8, the class colours of every figure) when ``labels`` is given,
    and ``/tf`` ``parent_frame`` -> ``camera`` (``pose``: the camera's 4x4 pose in ``parent_frame``)."""
    from estimator.map import class_palette
    from logs.messages import CameraInfo, Image, TFMessage, TransformStamped
    from scipy.spatial.transform import Rotation

    K = np.asarray(K, dtype=np.float64)
    h, w = depth_m.shape
    P = np.hstack([K, np.zeros((3, 1))])
    cam = "camera"
    out: list[tuple[str, Any]] = [
        ("/camera/color", Image.from_array(stamp_ns, cam, color, "rgb8")),
        ("/camera/depth", Image.from_array(stamp_ns, cam, depth_m.astype(np.float32), "32FC1")),
        ("/camera/info", CameraInfo(stamp_ns, cam, h, w, "plumb_bob", (0.0,) * 5, tuple(K.reshape(-1)),
                                    (1, 0, 0, 0, 1, 0, 0, 0, 1), tuple(P.reshape(-1)))),
    ]
    if labels is not None:
        ids = np.asarray(labels).astype(np.uint8)
        pal = np.zeros((256, 3), np.uint8)  # ids without a class (255) are black
        pal[:len(class_names)] = class_palette(len(class_names))
        out.append(("/camera/labels", Image.from_array(stamp_ns, cam, ids, "mono8")))
        out.append(("/camera/labels_color", Image.from_array(stamp_ns, cam, pal[ids], "rgb8")))
    T = np.asarray(pose, dtype=np.float64)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    out.append(("/tf", TFMessage((TransformStamped(stamp_ns, parent_frame, cam, tuple(T[:3, 3]), tuple(q)),))))
    return out


def log_frame(slog: Any, frame: CameraFrame, map_frame: Any, class_names: Sequence[str]) -> None:
    """One captured frame into a session log (:func:`camera_messages`, ``/tf`` base -> camera: the pose
    the map integrates). Header stamps: the device time when the camera has one, else the host
    receive time; the log's publish time is the host receive time."""
    stamp = frame.device_ns if frame.device_ns else frame.host_ns
    sem = map_frame.semantics
    labels = None if sem is None else (np.asarray(sem).argmax(axis=-1) if np.ndim(sem) == 3 else np.asarray(sem))
    for topic, msg in camera_messages(stamp, frame.color, frame.depth_m, map_frame.intrinsics, map_frame.pose,
                                      labels, class_names):
        slog.write(topic, msg, frame.host_ns)


# ----------------------------------------------------------------------------- mock wiring

class SegNetSegmenter(Segmenter):
    """The mock network (``mock_hw.segnet.SegNet``) as a :class:`~perception.segment.Segmenter`.

    The stand-in needs the truth behind an image (patch ids), so it looks up the render
    that produced this very colour array among the mock camera's recent frames; an image
    that did not come from ``camera`` is a ``ValueError``.
    """

    def __init__(self, camera: Any, config: Any = None) -> None:
        from mock_hw.segnet import SegNet

        self.camera = camera
        self.net = SegNet(camera.scene, config)
        self.classes = tuple(camera.scene.class_names)

    def _render_of(self, rgb: np.ndarray) -> Any:
        for t in reversed(list(self.camera._truth.values())):
            if t.render.color is rgb or np.shares_memory(t.render.color, rgb):
                return t.render
        raise ValueError("SegNetSegmenter: this image is not a recent frame of its mock camera")

    def _probs(self, rgb: np.ndarray) -> np.ndarray:
        return self.net.predict_probs(self._render_of(rgb))


class TruthSegmenter(SegNetSegmenter):
    """The mock camera's true labels as one-hot probabilities (no label where the ray missed)."""

    def _probs(self, rgb: np.ndarray) -> np.ndarray:
        lab = self._render_of(rgb).labels
        k = len(self.classes)
        out = np.zeros((*lab.shape, k), dtype=np.float32)
        ok = lab < k
        out[ok, lab[ok]] = 1.0
        return out


def open_any_camera(spec: str, *, clock: Any = None, scene: Any = None, pose_source: Any = None,
                    T_tool_camera: Any = None, **kw: Any) -> Camera:
    """A camera by spec, the mock included (not opened).

    ``mock[:rate=HZ,size=WxH,seed=N]``: a :class:`mock_hw.camera.MockCamera` of ``scene``
    (default: the friction-table scene with ``seed``) following ``pose_source`` (default:
    a fixed view over the table) at ``T_tool_camera`` (default: identity). Other specs
    go to :func:`drivers.spec.open_camera` with ``kw``.
    """
    from drivers.spec import open_camera, parse_camera_spec

    p = parse_camera_spec(spec)
    if p.kind != "mock":
        return open_camera(spec, clock=clock, **kw)
    from mock_hw.camera import MockCamera, parse_mock_options
    from mock_hw.scene import Camera as SceneCamera, TableScene

    opts = parse_mock_options(p.target)
    if scene is None:
        from estimator import MaterialTable

        scene = TableScene(MaterialTable.friction_rubber(), seed=opts.get("seed", 0))
    if pose_source is None:
        fixed = pose_matrix((scene.center_m[0], scene.center_m[1] - 0.3, 0.55, 2.6, 0.0, 0.0))
        pose_source = lambda: fixed  # noqa: E731
    w, h = opts.get("size", (640, 480))
    return MockCamera(scene, pose_source, np.eye(4) if T_tool_camera is None else T_tool_camera,
                      camera=SceneCamera.default(w, h), rate_hz=opts.get("rate_hz", 15.0), clock=clock,
                      address=spec, **kw)


# ----------------------------------------------------------------------------- the command

def _int(text: str, what: str) -> int:
    try:
        v = int(text)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a positive integer, got {text!r}") from None
    if v < 1:
        raise ValueError(f"{what} must be a positive integer, got {text!r}")
    return v


def _seed(text: str) -> int:
    try:
        return int(text)
    except (TypeError, ValueError):
        raise ValueError(f"--seed must be an integer, got {text!r}") from None


def _segmenter(spec: str, table: Any, camera: Camera) -> Segmenter | None:
    from perception.segment import OnnxSegmenter, parse_segmenter_spec

    if spec == "none":
        return None
    kind, model, side = parse_segmenter_spec(spec)
    if kind == "onnx":
        return OnnxSegmenter(model, table.names, side)
    if not hasattr(camera, "scene"):
        raise ValueError(f"--segmenter {spec} needs the mock camera (it reads the scene's truth)")
    return SegNetSegmenter(camera) if kind == "segnet" else TruthSegmenter(camera)


def _mock_session(args: argparse.Namespace, table: Any, T_tc: np.ndarray, n: int, every: int, on_frame: Any = None):
    """The mock cell: the scene in front of the base, the camera at the mock's true mounting riding a
    path through views over the table; arm poses from the path's 125 Hz state samples."""
    from feelit.calibrate_cmd import MOCK_T_TOOL_CAMERA
    from mock_hw.camera import ToolPath
    from mock_hw.clock import SimClock
    from mock_hw.scene import TableScene

    scene = TableScene(table, seed=_seed(args.seed), center_xy_m=(0.5, 0.0))
    mount = pose_matrix(MOCK_T_TOOL_CAMERA)
    keys = [T_wc @ np.linalg.inv(mount) for T_wc in scene.views(max(4, n * every // 2 + 1), seed=_seed(args.seed))]
    path = ToolPath(keys, segment_s=1.0)
    clock = SimClock(tick_s=0.001)
    cam = open_any_camera(args.camera if ":" in args.camera else "mock:rate=2", clock=clock, scene=scene,
                          pose_source=lambda: path(clock.monotonic_ns()), T_tool_camera=mount, keep_truth=4 * n * every)
    history = PoseHistory()
    for t in range(0, path.duration_ns + 60_000_000_001, 8_000_000):  # a 125 Hz state stream, a minute past the end
        history.add(t, path(t))
    seg = _segmenter(args.segmenter, table, cam)
    with cam:
        return capture_frames(cam, history, T_tc, seg, n, every=every, on_frame=on_frame)


def freedrive_cmd(args: argparse.Namespace) -> int:
    """``feelit look`` without views: ``--frames`` frames while the operator moves the arm, into ``--out``."""
    import sys

    from estimator.map.io import FolderWriter
    from estimator.table import MaterialTable
    from perception.calib_file import read_calibration
    from perception.segment import labels_from_probs, parse_segmenter_spec

    if args.segmenter != "none":
        parse_segmenter_spec(args.segmenter)  # bad input before any device or scene is opened
    if not args.out:
        raise ValueError("--out DIR: the frame folder to write (a map needs --views: --map-out)")
    table = MaterialTable.builtin(args.table)
    cal = read_calibration(args.calib)
    T_tc = cal.T_tool_camera
    n, every = _int(args.frames, "--frames"), _int(args.every, "--every")
    try:
        latency_s = float(args.latency_ms) / 1e3
    except ValueError:
        raise ValueError(f"--latency-ms must be a number, got {args.latency_ms!r}") from None
    slog = None
    if args.log:
        from logs import SessionLog

        if not str(args.log).endswith(".mcap"):
            raise ValueError(f"--log {args.log}: the session log's name must end in .mcap")
        slog = SessionLog(args.log, overwrite=args.overwrite, metadata={
            "session": {"command": "feelit look", "argv": " ".join(sys.argv), "camera": args.camera,
                        "robot": args.robot, "segmenter": args.segmenter},
            "camera_calibration": {"file": str(args.calib),
                                   "T_tool_camera": " ".join(f"{v:.9g}" for v in np.asarray(T_tc).reshape(-1))}})
        slog.add_file(args.calib)
    on_frame = None if slog is None else (lambda f, mf: log_frame(slog, f, mf, table.names))
    try:
        mock_cam, mock_arm = args.camera.split(":")[0] == "mock", args.robot.split(":")[0] == "mock"
        if mock_cam != mock_arm:
            raise ValueError("the mock camera rides only the mock arm: use --camera mock --robot mock together")
        if mock_cam:
            frames = _mock_session(args, table, T_tc, n, every, on_frame)
        else:
            from drivers.ur import URArm, parse_ur_spec

            host = parse_ur_spec(args.robot)
            cam = open_any_camera(args.camera)
            with URArm(host) as arm:
                history = PoseHistory().follow(arm)
                try:
                    seg = _segmenter(args.segmenter, table, cam)
                    with cam:
                        if cam.info.intrinsics.width != cal.intrinsics.width:
                            log.warning("camera resolution %dx%d differs from the calibration's %dx%d",
                                        cam.info.intrinsics.width, cam.info.intrinsics.height, cal.intrinsics.width,
                                        cal.intrinsics.height)
                        print(f"capturing {n} frames: move the arm over the scene", file=sys.stderr)
                        frames = capture_frames(cam, history, T_tc, seg, n, every=every, latency_s=latency_s,
                                                on_frame=on_frame)
                finally:
                    history.stop()
    except BaseException as e:
        if slog is not None:
            slog.close(f"exception: {type(e).__name__}")
        raise
    w = FolderWriter(args.out, table.names, overwrite=args.overwrite)
    for f in frames:
        sem = f.semantics
        if sem is not None and args.labels:
            sem = labels_from_probs(sem)
        w.add(f.color, f.depth, f.intrinsics, f.pose, sem)
    out = w.close()
    if slog is not None:
        slog.close()
        print(f"log: {args.log}")
    print(f"wrote {len(frames)} frames (poses camera-to-base, T_tool_camera from {args.calib}) to {out}; "
          f"build the map with: feelit map build {out} --out MAPDIR")
    return 0
