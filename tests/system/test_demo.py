"""`feelit demo`, shortened by its options, end to end: real drivers (ur_rtde, python-can) against
the mock cell, the map, the session log; then the log through replay --check and rosbags."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from estimator import MaterialTable
from loopback import free_ur_host

@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    # seed 1: among its touched patches the ice patch (seen as snow by the network) must be fixed
    cmd = [sys.executable, "-m", "feelit", "demo", "--seed", "1", "--views", "5", "--targets", "4",
           "--size", "160x120", "--speed", "2", "--host", free_ur_host(), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return out, r.stdout, json.loads((out / "summary.json").read_text())


def test_demo_prints_the_report_and_writes_its_files(demo_run):
    out, stdout, summary = demo_run
    for needle in ("true class", "vision alone", "vision + touch", "log:", "report:"):
        assert needle in stdout
    for name in ("session.mcap", "report.png", "topdown_class.png", "map_friction.ply", "map"):
        assert (out / name).exists(), name
    # two of the patches are mislabeled by the network stand-in in every view
    assert len(summary["mislabeled"]) >= 2
    assert 4 <= summary["n_probes"] <= 8


def _likelihood_ratio(table: MaterialTable, psi: float, a: str, b: str) -> float:
    """Density ratio N(psi; m_a, s_a) / N(psi; m_b, s_b) of the table's class models."""
    ia, ib = table.index(a), table.index(b)

    def pdf(i: int) -> float:
        z = (psi - table.mean[i]) / table.std[i]
        return math.exp(-0.5 * z * z) / table.std[i]

    return pdf(ia) / pdf(ib)


def test_touched_mislabeled_patches_come_out_right_where_the_touch_tells(demo_run):
    """A touch can only correct a label where friction separates the classes: for every touched patch
    the network mislabels and whose measured mu favours its true class over the network's by at least
    3:1 (the classes' own Gaussians), the posterior class over the patch is the true one."""
    _, _, summary = demo_run
    table = MaterialTable.friction_rubber()
    by_name = {p["name"]: p for p in summary["patches"]}
    checked = 0
    for name in summary["mislabeled"]:
        if name not in summary["touched"] or summary["measurements"].get(name) is None:
            continue
        p = by_name[name]
        net_cls = {"wood": "plastic", "ice": "snow", "concrete": "rock"}[p["true_class"]]
        if _likelihood_ratio(table, summary["measurements"][name], p["true_class"], net_cls) >= 3.0:
            assert p["posterior_class"] == p["true_class"], p
            checked += 1
    assert checked >= 1, "no decisive touch on a mislabeled patch: the check would be empty"
    # every chosen patch got its measurement (a probe may be retried once after a retracted abort)
    assert set(summary["measurements"]) == set(summary["touched"])
    assert summary["n_accepted"] == 4


def test_touches_improve_friction_and_accuracy(demo_run):
    _, _, s = demo_run
    assert s["touch_mu_abs_err"] < s["vision_mu_abs_err"]
    assert s["touch_decision_acc"] >= s["vision_decision_acc"]


def test_demo_log_passes_replay_check(demo_run):
    out, _, _ = demo_run
    r = subprocess.run([sys.executable, "-m", "feelit", "-v", "replay", "--check", "--no-progress",
                        str(out / "session.mcap")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "check passed" in r.stdout
    # every probe result and every belief was recomputed, each bit for bit
    _, _, summary = demo_run
    lines = r.stdout.splitlines()
    results = [ln for ln in lines if ln.startswith("probe ") and " result " in ln]
    beliefs = [ln for ln in lines if ln.startswith("belief ")]
    # an aborted (then retried) probe has no result to recompute
    assert len(results) == summary["n_probes"] - len(summary["aborts"]) and all("bit-equal" in ln for ln in results)
    assert len(beliefs) == summary["n_accepted"] and all("bit-equal" in ln for ln in beliefs)
    # and the map was rebuilt from the logged frames (with the logged vision model), every plan made
    # again on it and every touch applied again: the same label counts, targets and touched voxels
    assert any(ln.startswith("map from ") and " yes " in ln for ln in lines), r.stdout[-3000:]
    plans = [ln for ln in lines if ln.startswith("plan ")]
    rebuilt = [ln for ln in lines if ln.startswith("rebuilt map touch ")]
    assert len(plans) == len(summary["targets"]) and all(" yes " in ln for ln in plans), r.stdout[-3000:]
    assert len(rebuilt) == summary["n_accepted"] and all(" yes " in ln for ln in rebuilt), r.stdout[-3000:]


def test_demo_log_passes_the_doctor_checks_and_is_logged_throughout(demo_run):
    """`mcap doctor --strict-message-order`'s checks (logs.doctor), and the streams are logged
    without a missing sample from the moment the devices are open to the end."""
    from logs import open_log
    from logs.doctor import check_file

    out, _, _ = demo_run
    path = out / "session.mcap"
    rep = check_file(path)
    assert rep.ok, rep.errors[:5]
    r = open_log(path)
    for name, seq in (("/ft/wrench", r.wrench_arrays()["seq"]), ("/arm/tcp_pose", r.arm_states()["seq"])):
        assert np.array_equal(seq, np.arange(seq[0], seq[0] + len(seq))), name
    assert r.topics["/tf_static"].count == 1
    info = subprocess.run([sys.executable, "-m", "feelit", "info", str(path)], capture_output=True, text=True,
                          timeout=120)
    assert info.returncode == 0 and info.stdout.count("not logged: none") == 3, info.stdout[-3000:]


def test_demo_log_is_readable_by_rosbags(demo_run):
    from rosbags.highlevel import AnyReader

    from logs import open_log

    out, _, _ = demo_run
    path = out / "session.mcap"
    counts = {t: i.count for t, i in open_log(path).topics.items()}
    seen: dict[str, int] = {}
    with AnyReader([path]) as ar:
        for conn, _t, raw in ar.messages():
            msg = ar.deserialize(raw, conn.msgtype)
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            if conn.topic == "/estimator/belief":
                assert math.isclose(sum(msg.probabilities), 1.0, rel_tol=1e-9)
                assert len(msg.prior_alpha) == len(msg.class_names) == 8
            if conn.topic == "/camera/color":
                img = np.frombuffer(bytes(msg.data), np.uint8)
                assert img.size == msg.height * msg.step
    assert seen == counts
    for topic in ("/ft/wrench", "/arm/tcp_pose", "/probe/result", "/estimator/belief", "/camera/color", "/tf"):
        assert seen.get(topic, 0) > 0, topic
