"""`feelit probe --mock --map`: the mock cell's contact world is the table the map was made from
(`scene.json` beside `map.json`), and a map and a mock cell that disagree are reported in one line
before anything moves, and in the session log."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import pytest

from feelit.cli import main


def _feelit(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "feelit", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def demo_map(tmp_path_factory):
    """A small map of the demo's table (seed 1: 3 views at 160x120, true labels) with its scene record."""
    from estimator import MaterialTable
    from estimator.map import Frame, SemanticMap
    from mock_hw.scene import Camera, TableScene, scene_record, write_scene_record

    table = MaterialTable.builtin("friction")
    scene = TableScene(table, seed=1)
    smap = SemanticMap(table)
    for i, pose in enumerate(scene.views(3)):
        r = scene.render(pose, Camera.default(160, 120), view_index=i)
        smap.integrate(Frame(r.color, r.depth, r.intrinsics, r.pose, r.labels))
    d = tmp_path_factory.mktemp("demo") / "map"
    smap.save(d)
    write_scene_record(d, scene_record(scene))
    return d, scene


def test_probe_touches_the_maps_own_table(demo_map, tmp_path, ur_host):
    src, scene = demo_map
    d = tmp_path / "map"
    shutil.copytree(src, d)
    (ice,) = [p for p in scene.patches if p.class_name == "ice"]
    x, y = ice.center_m
    log = tmp_path / "s.mcap"
    r = _feelit("probe", "--mock", "--robot", ur_host, "--mock-speed", "2", "--map", str(d), "--at", f"{x},{y},0",
                "--yes", "--log", str(log))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "mock cell: mock scene seed 1" in r.stdout and "the map's table" in r.stdout
    assert "disagree" not in r.stdout + r.stderr
    m = float(re.search(r"measurement static ([0-9.]+)", r.stdout).group(1))
    # the ice patch's own static mu (0.21 for seed 1), not the uniform surface's 0.50 the mock cell had before:
    # the mock world's stick-slip peak is mu_s * Fn up to its 0.05 N force noise on 10 N (0.005) and the
    # extraction's fit; 0.02 is four times that and far below the 0.29 between the two surfaces
    assert abs(m - ice.mu) < 0.02, (m, ice.mu)
    from logs import open_log

    md = open_log(log).metadata()["mock_scene"]
    assert md["agrees"] == "yes" and md["mismatch"] == ""
    assert json.loads(md["cell_record"])["seed"] == 1


def test_a_map_and_a_mock_cell_that_disagree_are_reported_before_moving(demo_map, tmp_path, ur_host, capsys):
    d, scene = demo_map
    x, y = scene.patches[0].center_m
    at = f"--at={x},{y},0"
    # another seed of the demo's table: other friction draws
    assert main(["probe", "--mock", "--robot", ur_host, "--map", str(d), at, "--mock-scene", "2", "--dry-run"]) == 0
    out = capsys.readouterr()
    lines = [ln for ln in (out.out + out.err).splitlines() if "disagree" in ln]
    assert len(lines) == 1, out
    assert "made from mock scene seed 1" in lines[0] and "the mock cell is mock scene seed 2" in lines[0]
    assert "nothing moved" in out.out
    # a map that records no scene (built from camera frames, say)
    bare = tmp_path / "bare"
    shutil.copytree(d, bare)
    (bare / "scene.json").unlink()
    assert main(["probe", "--mock", "--robot", ur_host, "--map", str(bare), at, "--dry-run"]) == 0
    out = capsys.readouterr()
    assert "the map records no mock scene" in out.out + out.err


def test_mock_scene_bad_input(demo_map, tmp_path, capsys):
    d, _ = demo_map
    assert main(["probe", "--mock-scene", "3", "--robot", "127.0.0.1", "--ft", "can:virtual:x", "--at", "0.4,0,0",
                 "--dry-run"]) == 2
    assert "only with --mock" in capsys.readouterr().err
    assert main(["probe", "--mock", "--mock-scene", "ice", "--map", str(d), "--at", "0.3,0.15,0", "--dry-run"]) == 2
    assert "--mock-scene 'ice'" in capsys.readouterr().err
    bad = tmp_path / "bad"
    shutil.copytree(d, bad)
    rec = json.loads((bad / "scene.json").read_text())
    rec["patches"][2]["mu"] = "slippery"
    (bad / "scene.json").write_text(json.dumps(rec))
    assert main(["probe", "--mock", "--map", str(bad), "--at", "0.3,0.15,0", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "scene.json: patches[2].mu" in err and "Traceback" not in err


def test_record_round_trip_and_mismatch_phrases(demo_map):
    from estimator import MaterialTable
    from mock_hw.scene import demo_scene_record, read_scene_record, record_mismatch, record_world_patches

    d, scene = demo_map
    rec = read_scene_record(d)
    # the record rebuilt without rendering is the scene's own (the demo's default layout for seed 1)
    assert record_mismatch(rec, demo_scene_record(MaterialTable.builtin("friction"), 1)) is None
    assert "seed 2" in record_mismatch(rec, demo_scene_record(MaterialTable.builtin("friction"), 2))
    assert "the mock cell is a uniform surface" in record_mismatch(rec, None)
    # the world patches are the scene's: the same rectangles and static mu, box tops raised
    wp = record_world_patches(rec)
    assert [(w.name, w.static_mu) for w in wp] == [(p.name, p.mu) for p in scene.patches] + \
        [(b.name, b.mu) for b in scene.boxes]
    assert wp[-1].height_m == scene.boxes[-1].size_m[2]
