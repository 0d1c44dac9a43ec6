"""The cost of a look: ``feelit look --views N`` on the mock cell, split into the guarded moves (ur_rtde
against the mock UR, the probe's monitor) and the mapping (segmentation, logging, integration).

The mock cell runs ``--speed`` times faster than real time (the moves' real time scales with it; a
real arm's moves take the simulated time); the mapping is this host's CPU time per frame and does
not scale. The demo's table (seed 0) is viewed from ``N`` generated views (0.75 m, 35 deg) at 320x240
with the SegNet stand-in; views crossed at ``approach.speed_mm_s`` 250 mm/s.

``--quick``: 3 views at 160x120. Figures are measured on a shared machine; say so when quoting them.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any


class _Timed:
    """``obj`` with its method ``name`` timed (wall seconds, summed)."""

    def __init__(self, obj: Any, name: str) -> None:
        self.obj, self.seconds = obj, 0.0
        method = getattr(obj, name)

        def timed(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return method(*a, **kw)
            finally:
                self.seconds += time.perf_counter() - t0

        setattr(self, name, timed)


def run(n_views: int, size: tuple[int, int], speed: float, host: str) -> dict[str, float]:
    from drivers.camera import pose_matrix
    from estimator import MaterialTable
    from estimator.map import SemanticMap
    from feelit.calibrate_cmd import MOCK_T_TOOL_CAMERA
    from feelit.cell import mock_relaxation
    from feelit.look import SegNetSegmenter
    from feelit.look_session import LabelsOnly, demo_scene, generate_views, mock_camera_on, run_look
    from feelit.cell import hardware, mock_world
    from logs import SessionLog
    from probe.config import ProbeConfig

    table = MaterialTable.builtin("friction")
    scene = demo_scene(table, 0)
    T_tc = pose_matrix(MOCK_T_TOOL_CAMERA)
    x0, x1, y0, y1 = scene.extent_m
    views = generate_views((x0, y0, x1, y1), scene.table_z_m, T_tc, n_views)
    cfg = ProbeConfig().with_overrides({**mock_relaxation(speed), "safety.arm_stale_s": 1.0,
                                        "safety.overrun_s": 1.0, "safety.ft_stale_s": 1.0,
                                        "approach.speed_mm_s": 250.0})
    smap = _Timed(SemanticMap(table), "integrate")
    with tempfile.TemporaryDirectory() as d, hardware(mock=True, robot=host, ft_spec=None, mock_speed=speed,
                                                      world=mock_world("0", table, None),
                                                      ft_stale_s=cfg.safety.ft_stale_s) as (arm, ft, clock, _):
        cam = mock_camera_on(arm, scene, size, keep=n_views + 8)
        with cam, SessionLog(Path(d) / "look.mcap") as slog:
            seg = _Timed(LabelsOnly(SegNetSegmenter(cam)), "predict_probs")
            t_sim0, t0 = clock.monotonic_ns(), time.perf_counter()
            out = run_look(arm, ft, cam, cfg, views, T_tc, seg, smap, slog=slog, class_names=table.names,
                           clock=clock)
            wall = time.perf_counter() - t0
            sim = (clock.monotonic_ns() - t_sim0) * 1e-9
    if out.abort is not None:
        raise SystemExit(f"the look stopped: {out.abort.kind}: {out.abort.detail}")
    return {"views": float(len(out.map_frames)), "wall_s": wall, "sim_s": sim, "integrate_s": smap.seconds,
            "segment_s": seg.seconds, "voxels": float(len(smap.obj.surface_voxels()))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 views at 160x120")
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--speed", type=float, default=1.0, help="mock cell speed-up over real time [1]")
    ap.add_argument("--host", default="127.0.0.61", help="loopback address of the mock UR [127.0.0.61]")
    args = ap.parse_args()
    n, size = (3, (160, 120)) if args.quick else (args.views, (320, 240))
    r = run(n, size, args.speed, args.host)
    per = 1e3 / r["views"]
    moves = r["wall_s"] - r["integrate_s"] - r["segment_s"]
    print(f"look of {int(r['views'])} views at {size[0]}x{size[1]} on the mock cell ({args.speed:g}x real time): "
          f"{r['wall_s']:.1f} s wall, {r['sim_s']:.1f} s of the cell's time ({r['sim_s'] / r['views']:.2f} s a view "
          f"on a real arm at 250 mm/s), {int(r['voxels']):,} surface voxels")
    print(f"mapping after the moves: segmentation {per * r['segment_s']:.0f} ms a frame (the SegNet stand-in), "
          f"integration {per * r['integrate_s']:.0f} ms a frame; moves, frames and logging {moves:.1f} s")


if __name__ == "__main__":
    main()
