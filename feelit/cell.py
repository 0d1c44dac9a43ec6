"""The cell a session runs in, shared by ``feelit probe``, ``feelit look`` and ``feelit probe --look``:
the probe config from the command line (``--config``, ``--set``, ``--workspace``; the mock cell's
relaxed staleness limits), the arm and the sensor connected (:func:`hardware`, a mock cell or a real
UR), the mock cell's contact world and whether it is the map's table (:func:`mock_world`), the
session log's folder, its stream recorder, and the map a session opens."""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

__all__ = ["hardware", "config_from_args", "mock_relaxation", "MOCK_RELAXED_REAL_S", "format_relaxed", "MockWorld",
           "mock_world", "check_log_dir", "log_above", "record_streams", "open_map", "parse_overrides", "parse_workspace"]

log = logging.getLogger(__name__)


#: the staleness limits the mock cell runs with, in REAL seconds (the config holds simulated seconds:
#: these times the speed-up): its controller shares the host with the client, so its streams stall with
#: the host. Allowed only with safety.mock_cell (refused on a real arm), printed and logged
MOCK_RELAXED_REAL_S: dict[str, float] = {"safety.ft_stale_s": 0.1, "safety.arm_stale_s": 0.2, "safety.overrun_s": 0.2}


def mock_relaxation(speed: float) -> dict[str, Any]:
    """The overrides that put the probe config on the mock cell at ``speed`` x real time."""
    from probe.config import MOCK_CELL_STALE_MAX_S

    out: dict[str, Any] = {k: min(MOCK_CELL_STALE_MAX_S, v * speed) for k, v in MOCK_RELAXED_REAL_S.items()}
    out["safety.mock_cell"] = True
    return out


def parse_overrides(items: list[str]) -> dict[str, str]:
    out = {}
    for it in items:
        key, sep, val = it.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {it!r}: expected SECTION.KEY=VALUE")
        out[key.strip()] = val.strip()
    return out


@contextlib.contextmanager
def hardware(*, mock: bool, robot: str | None, ft_spec: str | None, mock_speed: float = 1.0,
             world: MockWorld | None = None, ft_stale_s: float = 0.02,
             controller_force_ceiling_n: float | None = None, rt_priority: int = 0
             ) -> Iterator[tuple[Any, Any, Any, Any]]:
    """(arm, ft, clock, rig-or-None), connected and started; closed on exit. ``mock``: a mock cell
    (:class:`mock_hw.rig.MockRig` on the loopback address ``robot``, default 127.0.0.2; its contact
    world ``world``, default a uniform surface) instead of the UR at ``robot`` and the sensor ``ft_spec``.
    ``controller_force_ceiling_n``: the controller-side force guard (``feelit.guard``; None: none);
    ``rt_priority``: SCHED_FIFO priority of the arm's state poller and the F/T reader (0: normal)."""
    from drivers import open_ft
    from drivers.ur import URArm
    from probe.realtime import session_gc

    rig = None
    with contextlib.ExitStack() as stack:
        # what each probe freezes stays frozen until the cell is closed: no full collection between probes
        stack.enter_context(session_gc())
        if mock:
            from mock_hw.rig import MockRig, RigConfig

            if not 0.1 <= mock_speed <= 8:
                raise ValueError(f"--mock-speed must be in [0.1, 8], got {mock_speed}")
            rig = stack.enter_context(MockRig(RigConfig(
                host=robot or "127.0.0.2", speed=mock_speed,
                patches=world.patches if world is not None else (),
                surface_z_m=world.surface_z_m if world is not None else 0.0)))
            robot, ft_spec, clock = rig.robot_host, rig.ft_spec, rig.clock
        else:
            if not robot or not ft_spec:
                raise ValueError("--robot and --ft are required (or --mock for the mock cell)")
            clock = None
        ft_kw: dict[str, Any] = {"stale_after_s": ft_stale_s}
        if rig is not None and ft_spec.startswith("can:slcan:"):
            ft_kw["sleep_after_open"] = 0  # the mock adapter does not reset on open (real ones may: keep python-can's 2 s)
        ft = open_ft(ft_spec, clock=clock, **ft_kw)  # SpecError (exit 2) before touching the arm
        # the RTDE watchdog: a hung, dead or disconnected client stops the arm (10 Hz on a real arm)
        # and the controller-side force ceiling: the program halts above it whatever this client does
        arm = URArm(robot, clock=clock, watchdog_hz=rig.watchdog_hz if rig is not None else 10.0,
                    controller_force_ceiling_n=controller_force_ceiling_n, rt_priority=rt_priority)
        stack.callback(arm.close)
        arm.connect()
        stack.enter_context(ft)
        if rt_priority > 0 and ft.reader_native_id is not None:
            from probe.realtime import set_rt_priority

            set_rt_priority(ft.reader_native_id, rt_priority, "F/T reader")
        yield arm, ft, arm.clock, rig


def config_from_args(args: argparse.Namespace, mock: bool, mock_speed: float) -> tuple[Any, dict[str, Any]]:
    """The probe config of ``--config``, ``--set`` and ``--workspace`` (unvalidated), with the mock
    cell's relaxed staleness limits when ``mock``: ``(config, relaxed)``. A real arm needs the
    workspace box set and never runs with ``safety.mock_cell``."""
    from probe.config import load_config

    overrides = parse_overrides(args.overrides)
    relaxed: dict[str, Any] = {}
    if mock:
        # the mock controller shares this host (a real one is its own computer): its state stream
        # stalls with the host, so the staleness limits are relaxed (printed, logged)
        relaxed = {k: v for k, v in mock_relaxation(mock_speed).items() if k not in overrides}
        overrides = {**{k: (str(v).lower() if isinstance(v, bool) else repr(v)) for k, v in relaxed.items()},
                     **overrides}
    if args.workspace:
        overrides.update(parse_workspace(args.workspace))
    cfg = load_config(args.config, overrides, validate=False)
    if cfg.safety.mock_cell and not mock:
        raise ValueError("safety.mock_cell = true relaxes the staleness limits for the simulated cell; a real arm "
                         "never runs with it")
    if not mock and not workspace_was_set(args, cfg):
        raise ValueError("set the workspace box before a real arm moves: --workspace X0,Y0,Z0,X1,Y1,Z1 (base frame, "
                         "m) or safety.workspace_min_m / workspace_max_m in --config; the default "
                         f"{list(cfg.safety.workspace_min_m)}..{list(cfg.safety.workspace_max_m)} m holds the robot "
                         "itself and the space below its base")
    return cfg, relaxed


def format_relaxed(relaxed: dict[str, Any]) -> str:
    """The mock cell's relaxed staleness limits as one line ('' when none was relaxed)."""
    if not any(k != "safety.mock_cell" for k in relaxed):
        return ""
    return ("mock cell: staleness limits relaxed to " + ", ".join(f"{k} = {v * 1e3:g} ms" for k, v in relaxed.items()
                                                                  if k != "safety.mock_cell")
            + " (the mock controller shares this host; a real arm keeps 20 / 100 / 100 ms)")


def parse_workspace(text: str) -> dict[str, str]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6:
        raise ValueError(f"--workspace {text!r}: expected six numbers X0,Y0,Z0,X1,Y1,Z1 (base frame, m)")
    return {"safety.workspace_min_m": f"[{v[0]!r}, {v[1]!r}, {v[2]!r}]",
            "safety.workspace_max_m": f"[{v[3]!r}, {v[4]!r}, {v[5]!r}]"}


def workspace_was_set(args: argparse.Namespace, cfg: Any) -> bool:
    """True if the operator chose the workspace box (flag, --set or a config that differs from the default)."""
    from probe.config import SafetyConfig

    if args.workspace or any(o.split("=")[0].strip().startswith("safety.workspace_") for o in args.overrides):
        return True
    d = SafetyConfig()
    return (tuple(cfg.safety.workspace_min_m), tuple(cfg.safety.workspace_max_m)) != (d.workspace_min_m,
                                                                                       d.workspace_max_m)


def check_log_dir(log_path: Path) -> None:
    """The log's folder must exist, or be one new level inside an existing folder (runs/ by default)."""
    parent = log_path.parent
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"--log {log_path}: {parent} is a file, not a folder")
    if not parent.exists() and not parent.parent.is_dir():
        raise ValueError(f"--log {log_path}: folder {parent.parent} does not exist (create it first)")


@contextlib.contextmanager
def log_above(line: Any) -> Iterator[None]:
    """Route the root logger's records through ``line`` (printed above the status line)."""
    root = logging.getLogger()
    old = list(root.handlers)
    fmt = old[0].formatter._fmt if old and old[0].formatter is not None else "%(levelname)s %(name)s: %(message)s"
    handler = line.log_handler(fmt=fmt)
    for h in old:
        root.removeHandler(h)
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        for h in old:
            root.addHandler(h)


def record_streams(raw_log: Any, slog: Any, arm: Any, ft: Any, cfg: Any, clock: Any,
                    camera_in_tool: Any = None) -> Any:
    """Log the arm and F/T streams (through ``slog``, e.g. the live filter) for the rest of the
    session, transit and answers too, and the transform tree; the recorder stops when ``raw_log``
    closes, before its last write.  Returns the log the probe routine gets (its own stream logging
    off: every sample is logged once, by the recorder)."""
    from .session_log import StreamRecorder, routine_log, static_transforms

    static = static_transforms(clock.monotonic_ns(), sensor_rotvec_rad=cfg.tool.sensor_rotvec_rad,
                               sensor_frame=cfg.tool.sensor_frame, camera_in_tool=camera_in_tool)
    raw_log.add_close_hook(StreamRecorder(slog, arm, ft, static=static).start().stop)
    return routine_log(slog)


@dataclass(frozen=True)
class MockWorld:
    """The mock cell's contact world for ``feelit probe --mock`` and whether it is the map's table.

    ``cell``: the scene record the cell is laid out from (:func:`mock_hw.scene.scene_record`; None: the
    uniform default surface); ``map_record``: the record beside the map or frame folder (None: none);
    ``mismatch``: one phrase when the two disagree (or there is no map to agree with: None)."""

    cell: dict[str, Any] | None
    map_record: dict[str, Any] | None
    mismatch: str | None
    has_map: bool
    patches: tuple[Any, ...] = ()
    surface_z_m: float = 0.0

    def describe(self) -> str:
        from mock_hw.scene import describe_record

        what = describe_record(self.cell) if self.cell is not None else "a uniform surface (mu_s 0.50, mu_k 0.40)"
        if not self.has_map:
            return what
        return what + (", the map's table" if self.mismatch is None else "")

    def metadata(self) -> dict[str, str]:
        from mock_hw.scene import describe_record

        return {"cell": describe_record(self.cell) if self.cell is not None else "uniform",
                "cell_record": json.dumps(self.cell), "map": describe_record(self.map_record),
                "agrees": "n/a" if not self.has_map else ("yes" if self.mismatch is None else "no"),
                "mismatch": self.mismatch or ""}


def mock_world(spec: str, table: Any, source_dir: str | None) -> MockWorld:
    """The contact world ``--mock-scene`` names (``auto``, ``uniform`` or a seed of the demo's table),
    checked against the scene record of the map or frame folder ``source_dir`` (None: no map)."""
    from mock_hw.scene import demo_scene_record, read_scene_record, record_mismatch, record_world_patches

    map_rec = read_scene_record(source_dir) if source_dir else None
    text = str(spec).strip().lower()
    if text == "auto":
        cell = map_rec
    elif text == "uniform":
        cell = None
    else:
        try:
            seed = int(text)
        except ValueError:
            raise ValueError(f"--mock-scene {spec!r}: expected auto, uniform or an integer seed") from None
        cell = demo_scene_record(table, seed)
    mismatch = record_mismatch(map_rec, cell) if source_dir else None
    patches = tuple(record_world_patches(cell)) if cell is not None else ()
    return MockWorld(cell, map_rec, mismatch, bool(source_dir), patches,
                     float(cell["table_z_m"]) if cell is not None else 0.0)


def open_map(args: argparse.Namespace, table: Any) -> Any:
    from estimator.map import SemanticMap

    if args.map:
        return SemanticMap.load(args.map, table)
    from estimator.map.io import iter_frames, read_folder

    smap = SemanticMap(table)
    n = 0
    for name, frame in iter_frames(read_folder(args.frames)):
        smap.integrate(frame)
        n += 1
    if n == 0:
        raise ValueError(f"--frames {args.frames}: no usable frame")
    log.info("built a map from %d frames of %s", n, args.frames)
    return smap
