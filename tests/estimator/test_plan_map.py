"""Regions without ground truth (the map's segments by class, colour, normals, connectedness) and the
planner over a map of the demo's table (seed 1: the network sees ice as snow, next to the snow patch),
``feelit plan`` and its targets file."""
from __future__ import annotations

import numpy as np
import pytest

from estimator import MaterialTable
from estimator.map import Frame, MapConfig, SemanticMap
from estimator.map.plan import PlanConfig, plan_touches
from estimator.map.select import RegionConfig, describe_region


@pytest.fixture(scope="module")
def world():
    from mock_hw.scene import Camera, TableScene
    from mock_hw.segnet import SegNet, SegNetConfig

    table = MaterialTable.builtin("friction")
    scene = TableScene(table, seed=1)
    net = SegNet(scene, SegNetConfig(seed=1))
    smap = SemanticMap(table, MapConfig())
    cam = Camera.default(160, 120)
    for i, pose in enumerate(scene.views(5)):
        r = scene.render(pose, cam, view_index=i)
        smap.integrate(Frame(r.color, r.depth, r.intrinsics, r.pose, net.predict(r)))
    return table, scene, smap


def _patch(scene, cls):
    return next(i for i, p in enumerate(scene.patches) if p.class_name == cls)


def _share(scene, smap, region, item):
    """Fraction of the region's voxels that belong to scene item ``item`` (truth)."""
    return float(np.mean(scene.truth_at(region.points())["patch_id"] == item))


def test_colour_splits_ice_seen_as_snow_from_the_snow_patch(world):
    table, scene, smap = world
    ice, snow = _patch(scene, "ice"), _patch(scene, "snow")
    centre = (*scene.patches[ice].center_m, 0.0)
    # the network calls the ice patch snow, so by class alone it joins the neighbouring snow patch
    by_class = smap.select_segment(centre, RegionConfig(radius_m=0.5, colour_tol=None, normal_tol_deg=None))
    assert table.names[smap.query(np.array([centre])).argmax[0]] == "snow"
    assert _share(scene, smap, by_class, snow) > 0.3
    # with colour (ice 170,215,235 vs snow 235,238,245: 0.27 apart on the 0-1 scale) it stays on the ice
    seg = smap.select_segment(centre, RegionConfig(radius_m=0.5))
    assert _share(scene, smap, seg, ice) > 0.95
    # and covers the patch: 20 x 30 cm at 1 cm voxels is 600 voxels, minus the edge voxels
    assert len(seg) > 450


def test_radius_cuts_the_region(world):
    _, scene, smap = world
    p = np.array([*scene.patches[0].center_m, 0.0])
    seg = smap.select_segment(p, RegionConfig(radius_m=0.05))
    assert 0 < len(seg) and np.max(np.linalg.norm(seg.points() - p, axis=1)) <= 0.05 + 1e-9
    assert "voxels, extent" in describe_region(seg, p)


def test_normals_face_up_on_the_table_and_split_box_sides(world):
    _, scene, smap = world
    n = smap.surface_normals()
    pts = smap.surface_points()
    top = scene.truth_at(pts)["patch_id"] >= 0
    top &= np.abs(pts[:, 2]) < 0.005
    tilt = np.degrees(np.arccos(np.clip(n[top, 2], -1, 1)))
    assert np.nanmedian(tilt) < 5.0  # a flat table: the TSDF gradient within a few degrees of +z
    # a box's side faces (vertical normals) are not in the table top's segment
    labels = smap.segment_labels(RegionConfig())
    side = np.isfinite(n[:, 2]) & (np.abs(n[:, 2]) < 0.3)
    assert side.any()
    sizes = np.bincount(labels)
    big = sizes[labels] >= 300  # the table-top patches' segments (600 voxels each)
    assert np.mean(big[side]) < 0.1


def test_segments_with_a_config_follow_the_patches(world):
    _, scene, smap = world
    segs = smap.segments(min_voxels=300, config=RegionConfig())
    # eight patches of 600 voxels: each one segment, each almost pure
    assert len(segs) == 8
    for s in segs:
        pid = scene.truth_at(s.region.points())["patch_id"]
        assert np.mean(pid == np.bincount(pid[pid >= 0]).argmax()) > 0.95


def test_plan_candidates_are_valid_sorted_and_their_regions_are_what_a_touch_selects(world):
    table, scene, smap = world
    pc = PlanConfig(max_candidates=12)
    seen: list[tuple] = []

    def valid(point, normal):
        seen.append(tuple(point))
        return point[1] < 0.2  # a workspace cut that leaves some candidates out

    plan = plan_touches(smap, 0.25, config=pc, valid=valid)
    assert plan.candidates and plan.rejected["not valid"] > 0
    gains = [c.gain for c in plan.candidates]
    assert gains == sorted(gains, reverse=True)
    for c in plan.candidates:
        assert c.point_m[1] < 0.2
        assert np.degrees(np.arccos(c.normal[2])) <= pc.max_tilt_deg
        again = smap.select_segment(c.point_m, RegionConfig())
        np.testing.assert_array_equal(again.sorted_keys(), c.region.sorted_keys())
    best = plan.best(3)
    assert len(best) == 3
    for i, a in enumerate(best):
        for b in best[i + 1:]:
            shared = np.intersect1d(a.region.sorted_keys(), b.region.sorted_keys()).size
            assert shared <= 0.5 * min(len(a.region), len(b.region))
    # the expected wrong decisions over the surface: the sum of the voxels' errors now
    assert 0 < plan.err_total < plan.n_surface


def test_a_touch_lowers_the_value_of_touching_there_again(world):
    table, scene, smap = world
    m = SemanticMap.__new__(SemanticMap)
    m.__dict__.update(smap.__dict__)  # a shallow copy: touches make a new history, the original is kept
    plan = plan_touches(m, 0.25, config=PlanConfig(max_candidates=8))
    top = plan.candidates[0]
    patch = scene.patch_at(top.point_m[0], top.point_m[1])
    m.touch(top.region, patch.mu)
    again = plan_touches(m, 0.25, config=PlanConfig(max_candidates=48))
    same = [c for c in again.candidates if np.intersect1d(c.region.sorted_keys(), top.region.sorted_keys()).size
            > 0.5 * len(top.region)]
    assert all(c.gain < 0.5 * top.gain for c in same)
    assert smap.n_touched_voxels == 0


def test_feelit_plan_writes_targets_that_probe_reads(world, tmp_path, capsys):
    from feelit.cli import main
    from probe.targets import load_targets

    table, scene, smap = world
    smap.save(tmp_path / "map")
    out = tmp_path / "t.toml"
    assert main(["plan", "--map", str(tmp_path / "map"), "--n", "2", "--out", str(out), "--candidates", "8"]) == 0
    text = capsys.readouterr().out
    assert "expected wrong decisions" in text and "best 2" in text
    targets = load_targets(out)
    assert [t.region_id for t in targets] == ["plan0", "plan1"]
    # bad input: one line, exit 2
    assert main(["plan", "--map", str(tmp_path / "map"), "--n", "0"]) == 2
    assert main(["plan", "--map", str(tmp_path / "map"), "--region-radius", "-1"]) == 2
    assert main(["plan", "--map", str(tmp_path / "map"), "--out", str(out)]) == 2  # exists
    err = capsys.readouterr().err
    assert "--n must be >= 1" in err and "radius_m must be positive" in err and "exists" in err


def test_the_session_touches_the_segment_it_showed_in_the_plan(world):
    from probe.config import ProbeConfig, Target
    from probe.session import RegionTracker, format_plan

    table, scene, smap = world
    m = SemanticMap.__new__(SemanticMap)
    m.__dict__.update(smap.__dict__)
    m.touches = []
    tracker = RegionTracker(table, smap=m, region=RegionConfig(radius_m=0.1), log_map=False)
    p = (*scene.patches[_patch(scene, "ice")].center_m, 0.0)
    shown = tracker.preview(p)
    assert 0 < len(shown) and np.max(np.linalg.norm(shown.points() - np.array(p), axis=1)) <= 0.1 + 1e-9

    class Info:
        model = serial = firmware = address = kind = "x"

    text = format_plan(ProbeConfig(), [Target(p, region_id="ice")], Info(), Info(), [describe_region(shown, p)])
    assert f"updates: {len(shown)} voxels, extent" in text
    ans = tracker.touch("ice", p, 0.19, 0)
    assert ans.n_voxels == len(shown) == m.n_touched_voxels
    assert smap.n_touched_voxels == 0


def test_plan_refuses_what_it_cannot_value(world):
    table, scene, smap = world
    pop = SemanticMap(table, MapConfig(), model="population")
    with pytest.raises(ValueError, match="region model"):
        plan_touches(pop, 0.25)
    empty = SemanticMap(table, MapConfig())
    with pytest.raises(ValueError, match="no surface voxels"):
        plan_touches(empty, 0.25)

    def refuse(point, normal):
        raise ValueError("outside the workspace")

    plan = plan_touches(smap, 0.25, config=PlanConfig(max_candidates=4), valid=refuse)
    assert plan.candidates == [] and plan.rejected["not valid"] > 0
    with pytest.raises(ValueError, match="max_tilt_deg"):
        PlanConfig(max_tilt_deg=100)
    with pytest.raises(ValueError, match="colour_tol"):
        RegionConfig(colour_tol=-0.1)


def test_region_flags_switch_criteria_off(world, tmp_path, capsys):
    from feelit.cli import main

    _, _, smap = world
    smap.save(tmp_path / "map")
    assert main(["plan", "--map", str(tmp_path / "map"), "--candidates", "4", "--region-colour-tol", "off",
                 "--region-normal-deg", "off", "--show", "2"]) == 0
    assert "candidates valued: 4" in capsys.readouterr().out


def _plane(nx=20, ny=10):
    """Voxels of a flat nx x ny plane at z = 0, sorted by packed key (what segment_labels needs)."""
    from estimator.map.base import pack_keys

    x, y = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    vox = np.stack([x.ravel(), y.ravel(), np.zeros(x.size, dtype=np.int64)], axis=1).astype(np.int64)
    return vox[np.argsort(pack_keys(vox))]


def test_edge_rows_join_the_side_they_are_on():
    from estimator.map.select import segment_labels

    vox = _plane()
    x, y = vox[:, 0], vox[:, 1]
    a, b = np.array([0.8, 0.2, 0.2]), np.array([0.2, 0.2, 0.8])
    col = np.where((x < 10)[:, None], a, b)
    # the two columns on the edge blend both colours: 0.30 from their own side and 0.25 from each other,
    # both over the 0.12 tolerance
    col[x == 9] = 0.65 * a + 0.35 * b
    col[x == 10] = 0.35 * a + 0.65 * b
    normals = np.tile([0.0, 0.0, 1.0], (len(vox), 1))
    # the plane's last row (y = 9) is a table edge: its normal turned 50 degrees
    t = np.radians(50.0)
    normals[y == 9] = [0.0, np.sin(t), np.cos(t)]
    classes = np.zeros(len(vox), dtype=np.int64)
    lab = segment_labels(vox, classes, col, normals, RegionConfig())
    left, right = lab[(x == 0) & (y == 0)][0], lab[(x == 19) & (y == 0)][0]
    assert left != right
    np.testing.assert_array_equal(lab[x < 10], left)  # the blended column 9 and the turned edge row included
    np.testing.assert_array_equal(lab[x >= 10], right)
    # a row of another label stays out (the network says it is something else)
    classes2 = classes.copy()
    classes2[y == 9] = 1
    lab2 = segment_labels(vox, classes2, col, normals, RegionConfig())
    assert not np.isin(lab2[y == 9], lab2[y < 9]).any()
    # a face at 90 degrees (a box's side) is not an edge row: it keeps its own part
    n3 = normals.copy()
    n3[y == 9] = [0.0, 1.0, 0.0]
    lab3 = segment_labels(vox, classes, col, n3, RegionConfig())
    assert not np.isin(lab3[y == 9], lab3[y < 9]).any()


def test_a_patch_vision_cannot_resolve_stays_one_region():
    """Seed 0's network calls concrete "rock"; the calibrated vision model then gives the rock patch
    about 50/50 rock / concrete, and the posterior argmax flips from voxel to voxel. The region rule
    follows the network's labels, so the patch stays one part."""
    from estimator.map.select import segment_labels, surface_colours, surface_normals
    from feelit.demo import DemoOptions, _fit_vision_model
    from mock_hw.scene import Camera, TableScene
    from mock_hw.segnet import SegNet, SegNetConfig

    table = MaterialTable.builtin("friction")
    scene = TableScene(table, seed=0)
    cfg = SegNetConfig(seed=0)
    net = SegNet(scene, cfg)
    smap = SemanticMap(table, MapConfig(), vision=_fit_vision_model(table, TableScene, SegNet, cfg, DemoOptions(seed=0)))
    cam = Camera.default(160, 120)
    for i, pose in enumerate(scene.views(5)):
        r = scene.render(pose, cam, view_index=i)
        smap.integrate(Frame(r.color, r.depth, r.intrinsics, r.pose, net.predict(r)))
    vox = smap.surface_voxels()
    rock = scene.truth_at(vox * smap.config.voxel_size_m)["patch_id"] == _patch(scene, "rock")

    def largest_share(labels):
        return np.bincount(labels[rock]).max() / rock.sum()

    by_labels = smap.segment_labels(RegionConfig())
    q = smap.query_voxels(vox)
    by_argmax = segment_labels(vox, q.argmax, surface_colours(smap), surface_normals(smap), RegionConfig())
    assert largest_share(by_argmax) < 0.9  # what the posterior's argmax made of it
    assert largest_share(by_labels) > 0.97


def _old_segment_labels(vox, classes, colours, normals, colour_tol, normal_tol_deg):
    """The region rule of sessions logged before 2026-12-18, written out again (commit 0724a44's
    segment_labels): neighbours join when class, colour and normal all agree; no edge rows."""
    import math

    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from estimator.map.base import pack_keys

    n = vox.shape[0]
    keys = pack_keys(vox)
    rows, cols = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if (dx, dy, dz) <= (0, 0, 0):
                    continue
                nk = pack_keys(vox + np.array([dx, dy, dz]))
                pos = np.minimum(np.searchsorted(keys, nk), n - 1)
                hit = keys[pos] == nk
                hit &= classes[pos] == classes
                hit &= np.sum((colours[pos] - colours) ** 2, axis=1) <= colour_tol ** 2
                hit &= ~(np.sum(normals[pos] * normals, axis=1) < math.cos(math.radians(normal_tol_deg)))
                rows.append(np.flatnonzero(hit))
                cols.append(pos[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    _, comp = connected_components(coo_matrix((np.ones(r.size), (r, c)), shape=(n, n)), directed=False)
    return comp


def test_the_rule_of_older_sessions_is_kept_for_their_replay(world):
    """Sessions logged before the labels rule replay with theirs (probe.replay.map_rebuild's legacy
    defaults): the class from the posterior argmax and no edge rows, the same parts as the old code.
    On this map the two rules differ."""
    from estimator.map.select import surface_colours, surface_normals
    from probe.replay.map_rebuild import _LEGACY_REGION

    _, _, smap = world
    legacy = RegionConfig(**_LEGACY_REGION)
    old = smap.segment_labels(legacy)
    vox = smap.surface_voxels()
    ref = _old_segment_labels(vox, smap.query_voxels(vox).argmax, surface_colours(smap), surface_normals(smap),
                              legacy.colour_tol, legacy.normal_tol_deg)
    # the same partition (component numbering may differ): each part of one is one part of the other
    pairs = np.unique(np.stack([old, ref], axis=1), axis=0)
    assert len(pairs) == len(np.unique(old)) == len(np.unique(ref))
    new = smap.segment_labels(RegionConfig())
    both = np.unique(np.stack([old, new], axis=1), axis=0)
    assert not len(both) == len(np.unique(old)) == len(np.unique(new))  # different partitions
    with pytest.raises(ValueError, match="class_from"):
        RegionConfig(class_from="posterior")
