"""`feelit replay` on a whole operator session of the simulated cell: per-probe friction traces,
material-table overrides and the `--out` plots.

One session log (module fixture, ~8 s): target "high" expects the surface 20 mm too high, so it
aborts (no_contact) and is retried once (probes 0 and 1), then two accepted probes of region "a"
(probes 2 and 3), each followed by a logged answer.  The simulated clock does not move between
probes, so each accepted probe starts at the instant the previous one ended: the samples stamped
at that instant belong to the previous probe's runner, and replay must not give them to the next
(the probe record's sequence ranges say which samples each probe used).
"""
from __future__ import annotations

import io
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from estimator import MaterialTable, RegionBelief
from logs import SessionLog, open_log
from probe.answer import table_metadata
from feelit.cli import main as feelit
from probe.config import ProbeConfig, Target
from probe.replay import run_replay
from probe.record import (BELIEF_TOPIC, FRICTION_TOPIC, RECORD_FORMAT, WRENCH_TOPIC, friction_sample_arrays,
                          probe_data_from_log, read_probe_record)
from probe.replay.beliefs import RECOMPUTER as BELIEFS
from probe.replay.beliefs import override_table
from probe.replay.probe_results import compare_friction_samples, friction_from_log, recompute_friction_samples
from probe.session import RegionTracker, run_session
from simprobe import TARGET, rig_for

TABLE = MaterialTable.friction_rubber()


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_session") / "session.mcap"
    meta = {"session": {"command": "test"}, "material_table": table_metadata(TABLE)}
    targets = [Target((0.4, 0.0, 0.02), region_id="high"), Target(TARGET.point_m, region_id="a"),
               Target((0.45, 0.05, 0.0), region_id="a")]
    rig = rig_for(0.6, 0.45, noise_n=0.5, seed=11)
    with SessionLog(path, metadata=meta) as slog, rig:
        outcome = run_session(rig.arm, rig.ft, ProbeConfig(), targets, tracker=RegionTracker(TABLE), log_=slog,
                              clock=rig.clock, out=io.StringIO(), retries=1)
    kinds = [r.abort.kind if r.abort else "ok" for r in outcome.results]
    assert kinds == ["no_contact", "no_contact", "ok", "ok"], kinds
    assert [len(a.measurements) for a in outcome.answers] == [1, 2]
    return path, outcome


def _copy_log(src, dst, edit):
    """Copy an MCAP file record by record with mcap's own reader and writer; ``edit(topic, index on
    that topic, data) -> bytes | None`` replaces a message's payload (None drops the message)."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        rd = make_reader(f)
        w = Writer(g)
        w.start(profile="ros2", library="test")
        schemas, channels, counts = {}, {}, {}
        for sch, ch, msg in rd.iter_messages(log_time_order=False):
            if sch.id not in schemas:
                schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
            if ch.id not in channels:
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, schemas[sch.id], ch.metadata)
            i = counts.get(ch.topic, 0)
            counts[ch.topic] = i + 1
            data = edit(ch.topic, i, msg.data)
            if data is not None:
                w.add_message(channels[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
        f.seek(0)
        for m in make_reader(f).iter_metadata():
            w.add_metadata(m.name, m.metadata)
        w.finish()


def _friction_rows(comparisons):
    return {c.name: c for c in comparisons if c.name.endswith("friction samples")}


def test_every_probe_replays_bit_for_bit_across_probe_boundaries(session, capsys):
    path, outcome = session
    with open_log(path) as reader:
        for res in outcome.results[2:]:
            again = friction_from_log(reader, res.probe_id)
            assert again.equals(res.friction), f"probe {res.probe_id}"
        fs = friction_sample_arrays(reader)
        # the vectorised CDR decode gives what the typed decoder gives, message for message
        typed = [m.msg for m in reader.messages(FRICTION_TOPIC)]
        assert len(typed) == len(fs["stamp_ns"]) > 1000
        for k in ("stamp_ns", "probe_id", "normal_force_n", "tangential_force_n", "mu", "slip_speed_m_s", "phase"):
            assert np.array_equal(fs[k], np.array([getattr(m, k) for m in typed])), k
    assert feelit(["-v", "replay", str(path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "check passed" in out
    for pid in (2, 3):
        line = next(ln for ln in out.splitlines() if ln.startswith(f"probe {pid} friction samples"))
        n = int(np.count_nonzero(outcome.results[pid].friction.phase != 0))
        assert f"{n} samples: stamps, Fn, Ft, mu, speed, phase bit-equal" in line and " yes " in line


def test_replay_selects_exactly_the_live_samples_by_sequence_number(session):
    """Probes 2 and 3 run back to back on a simulated clock that does not move between them, so
    probe 3's window starts at the instant probe 2's ends: a selection by time alone would give
    probe 3 samples that probe 2's runner received. The record's sequence ranges select exactly
    the arrays the live extraction used."""
    path, outcome = session
    live2, live3 = outcome.results[2].data, outcome.results[3].data
    assert live3.window_ns[0] <= live2.window_ns[1]  # the windows share an instant
    assert live2.wrench_seq[1] < live3.wrench_seq[0] and live2.arm_seq[1] < live3.arm_seq[0]
    with open_log(path) as reader:
        for live in (live2, live3):
            pid = next(r.probe_id for r in outcome.results if r.data is live)
            rec = read_probe_record(reader, pid)
            assert rec.record_format == RECORD_FORMAT and rec.wrench_seq == live.wrench_seq
            got = probe_data_from_log(reader, rec)
            for k in ("wrench_ns", "wrench", "wrench_status", "pose_ns", "position_m", "orientation_xyzw"):
                assert np.array_equal(getattr(got, k), getattr(live, k)), (pid, k)
        # what a window-only selection would have given probe 3: the shared instant's samples too
        by_time = reader.wrench_arrays(WRENCH_TOPIC, *live3.window_ns)["seq"]
        assert np.count_nonzero(by_time < live3.wrench_seq[0]) > 0


def test_one_altered_friction_sample_fails_the_check(session, tmp_path, capsys):
    path, outcome = session
    with open_log(path) as reader:
        fs = friction_sample_arrays(reader)
    k = int(np.flatnonzero(fs["probe_id"] == 3)[100])  # the 101st logged sample of probe 3
    old_mu = float(fs["mu"][k])
    new_mu = float(np.nextafter(old_mu, 1.0))  # one ulp: only a bit-for-bit comparison sees it

    def bump(topic, i, data):
        if topic != FRICTION_TOPIC or i != k:
            return data
        assert data.count(struct.pack("<d", old_mu)) == 1
        return data.replace(struct.pack("<d", old_mu), struct.pack("<d", new_mu))

    bad = tmp_path / "altered.mcap"
    _copy_log(path, bad, bump)
    assert feelit(["-v", "replay", str(bad), "--check"]) == 1
    io_ = capsys.readouterr()
    assert "check FAILED: 1 result(s) differ from the log: probe 3 friction samples" in io_.err
    lines = {ln.split("  ")[0]: ln for ln in io_.out.splitlines()}
    assert " yes " in lines["probe 2 friction samples"]
    line = lines["probe 3 friction samples"]
    assert " NO " in line and f"mu {abs(new_mu - old_mu):.3g}," in line and "Fn 0 N, Ft 0 N" in line, line


def test_compare_friction_samples_sees_a_relabelled_phase_and_a_missing_sample(session):
    path, outcome = session
    f = outcome.results[2].friction
    with open_log(path) as reader:
        fs = friction_sample_arrays(reader)
    mine = {k: v[fs["probe_id"] == 2] for k, v in fs.items()}
    assert compare_friction_samples(mine, f)[0]
    relabelled = dict(mine, phase=mine["phase"].copy())
    relabelled["phase"][5] = "steady" if relabelled["phase"][5] != "steady" else "stick"
    equal, detail = compare_friction_samples(relabelled, f)
    assert not equal and "1 phase label(s) differ" in detail and "max |diff| Fn 0 N, Ft 0 N, mu 0," in detail
    # one sample missing: the counts and the stamps say so
    n = len(mine["stamp_ns"])
    dropped = {k: np.delete(v, 7) for k, v in mine.items()}
    equal, detail = compare_friction_samples(dropped, f)
    assert not equal and f"{n - 1} logged vs {n} recomputed samples" in detail
    assert "stamps: 0 only logged, 1 only recomputed" in detail and f"{n - 1} at common stamps" in detail


def test_a_probe_override_is_reported_per_probe_but_does_not_fail_the_check(session, capsys):
    path, _ = session
    assert feelit(["-v", "replay", str(path), "--check", "--set", "probe.filter.cutoff_hz=9"]) == 0
    out = capsys.readouterr().out
    assert "check passed (overridden results not counted)" in out
    for pid in (2, 3):
        line = next(ln for ln in out.splitlines() if ln.startswith(f"probe {pid} friction samples"))
        assert "overridden" in line and "max |diff| Fn" in line
        # a 9 Hz instead of the logged low-pass changes the forces, not the tool speed
        fn = float(line.split("max |diff| Fn ")[1].split(" N")[0])
        assert fn > 1e-3 and "speed 0 m/s" in line


def _shifted_table(tmp_path, shift):
    """friction_rubber with every class mean moved by ``shift``, classes written in reverse order."""
    rows = [f'[[class]]\nname = "{n}"\nmean = {float(m) + shift!r}\nstd = {float(s)!r}\n'
            for n, m, s in zip(TABLE.names[::-1], TABLE.mean[::-1], TABLE.std[::-1])]
    p = tmp_path / "shifted.toml"
    p.write_text('name = "shifted"\nvalid_range = [0.0, 10.0]\n' + "\n".join(rows))
    return p


def test_a_table_override_moves_the_recomputed_beliefs(session, tmp_path, capsys):
    path, outcome = session
    toml = _shifted_table(tmp_path, 0.1)
    with open_log(path) as reader:
        rows = run_replay(reader, {"estimator.table": str(toml)}, recomputers=[BELIEFS]).comparisons
        msgs = [m.msg for m in reader.messages(BELIEF_TOPIC)]
    assert len(rows) == 2
    shifted = override_table(str(toml), TABLE)
    assert shifted.names == TABLE.names and np.allclose(shifted.mean, TABLE.mean + 0.1)
    for c, m in zip(rows, msgs):
        assert c.overridden and not c.equal and "differs:" in c.detail and "'shifted'" in c.detail
        # independently: the seed's region model with the shifted table, the logged prior and touches
        want = RegionBelief.from_vision(shifted, np.asarray(m.prior_alpha), m.kappa0, m.strength)
        want = want.touch_many(np.asarray(m.measurements))
        got = float(c.recomputed.split("E=")[1])
        assert got == pytest.approx(float(want.mean()), abs=5e-7)  # the table prints 6 significant digits
        # every class 0.1 higher: the touches (mu ~0.6) weigh against a prior now centred higher,
        # so E[mu] rises, by less than the shift
        assert m.property_mean[0] + 0.01 < got < m.property_mean[0] + 0.1
    assert feelit(["-v", "replay", str(path), "--check", "--set", f"estimator.table={toml}"]) == 0
    out = capsys.readouterr().out
    assert "check passed (overridden results not counted)" in out and "overridden" in out
    # the logged table by its builtin name: recomputed bit for bit, still marked overridden
    with open_log(path) as reader:
        rows = run_replay(reader, {"estimator.table": "friction"}, recomputers=[BELIEFS]).comparisons
    assert rows and all(c.equal and c.overridden for c in rows)


@pytest.mark.parametrize("value,message", [
    ("nosuch", "unknown table 'nosuch'"),
    ("doors", "other classes than the logged table"),
    ("missing.toml", "cannot read material table"),
    ("bad.toml", "not valid TOML"),
    ("", "empty"),
])
def test_a_bad_table_override_is_a_one_line_error(session, tmp_path, monkeypatch, capsys, value, message):
    path, _ = session
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("name = [\n")
    assert feelit(["-v", "replay", str(path), "--set", f"estimator.table={value}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("feelit: error: --set estimator.table") and message in err and "\n" not in err, err


def test_an_unknown_estimator_override_is_rejected(session, capsys):
    path, _ = session
    assert feelit(["-v", "replay", str(path), "--set", "estimator.tabel=friction"]) == 2
    err = capsys.readouterr().err
    assert "--set estimator.tabel: replay sets only estimator.kappa0" in err and "estimator.table" in err


def _rgb(path):
    import matplotlib.image as mpimg

    img = mpimg.imread(str(path))
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400, img.shape
    return img[..., :3]


def _near(img, hex_color, tol=0.08):
    """How many pixels are within ``tol`` (per channel, 0..1) of a matplotlib colour."""
    c = np.array([int(hex_color[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    return int(np.count_nonzero(np.all(np.abs(img - c) < tol, axis=-1)))


C0, C1 = "#1f77b4", "#ff7f0e"  # matplotlib's default cycle: logged posterior / Fn, recomputed posterior


def test_out_writes_trace_and_belief_density_plots(session, tmp_path, capsys):
    path, _ = session
    out = tmp_path / "plots"
    assert feelit(["-v", "replay", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["belief_0_a.png", "belief_1_a.png", "probe_0_traces.png", "probe_1_traces.png",
                     "probe_2_traces.png", "probe_3_traces.png"], names
    for n in names:
        p = out / n
        assert f"wrote {p}" in printed
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 15_000
        img = _rgb(p)
        # not a blank canvas: a real share of the pixels is drawn, and in more than one colour
        assert np.mean(np.any(img < 0.9, axis=-1)) > 0.02 and img.std() > 0.05
        if n not in ("probe_0_traces.png", "probe_1_traces.png"):  # those two aborted: raw force, no Fn
            assert _near(img, C0) > 100, n  # the posterior curve and bars / the Fn trace
        if n.startswith("belief"):
            assert _near(img, C1) < 20, n  # no recomputed curve without overrides
    # with a table override the recomputed prior and posterior are drawn over the logged ones
    out2 = tmp_path / "plots_shifted"
    with open_log(path) as reader:
        rep = run_replay(reader, {"estimator.table": str(_shifted_table(tmp_path, 0.1))}, out2, recomputers=[BELIEFS])
    assert sorted(p.name for p in rep.plots) == ["belief_0_a.png", "belief_1_a.png"]
    assert _near(_rgb(out2 / "belief_1_a.png"), C1) > 100


# ----------------------------------------------------------------------------- figure contents
# The figures are inspected as matplotlib objects (lines found by their gid, legend texts), not as pixels.

def _by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def _legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _overlaps(boxes):
    """Pairs of display-space bounding boxes that intersect."""
    return [(i, j) for i in range(len(boxes)) for j in range(i + 1, len(boxes)) if boxes[i].overlaps(boxes[j])]


def test_the_trace_figure_draws_the_whole_probe_and_marks_mu_s_and_mu_k(session):
    import matplotlib.pyplot as plt

    from logs import messages as M
    from probe.replay.probe_results import probe_trace_figure, probe_traces

    path, _ = session
    with open_log(path) as reader:
        traces = probe_traces(reader, {})
        logged = {m.msg.probe_id: m.msg for m in reader.messages("/probe/result") if isinstance(m.msg, M.ProbeResult)}
        drag_samples = friction_sample_arrays(reader)
    assert [tr.probe_id for tr in traces] == [0, 1, 2, 3]
    assert [tr.raw_force_n is None for tr in traces] == [False, False, True, True]  # 0 and 1 never touched
    for tr in traces[2:]:
        fig = probe_trace_figure(tr)
        try:
            strip, forces, mus = fig.axes[:3]
            phases = {name: (b, e) for name, b, e in tr.phases}
            t0 = min(b for b, _ in phases.values())
            slide = tuple((v - t0) * 1e-9 for v in phases["slide"])
            (fn,) = _by_gid(forces, "Fn")
            x = fn.get_xdata()
            # Fn over the whole probe (approach to the final tare), not only the logged drag samples
            n_drag = int(np.count_nonzero(drag_samples["probe_id"] == tr.probe_id))
            assert len(x) > 2 * n_drag
            assert x[0] < (phases["tare"][1] - t0) * 1e-9 and x[-1] > (phases["retract"][0] - t0) * 1e-9
            in_approach = x < (phases["approach"][1] - t0) * 1e-9
            assert in_approach.any() and np.all(np.abs(fn.get_ydata()[in_approach]) < 2.0)  # in the air: ~0 N
            # mu_s: one marker at the slip onset, inside the slide, at the live result's mu_static
            (ms,) = _by_gid(mus, "mu_s")
            (xs,), (ys,) = ms.get_xdata(), ms.get_ydata()
            assert ys == logged[tr.probe_id].mu_static and slide[0] < xs < slide[1]
            # mu_k: a level at the live result's mu_kinetic over the steady window, after the slip
            (mk,) = _by_gid(mus, "mu_k")
            k0, k1 = mk.get_xdata()
            assert list(mk.get_ydata()) == [logged[tr.probe_id].mu_kinetic] * 2
            assert xs < k0 < k1 <= slide[1] + 1e-9
            # the mu trace over that window sits on the level: the filtered |Ft| / Fn and the kinetic
            # estimate (signed, robust) differ by the cross-track force and the estimate's spread (the
            # rig's noise is 0.5 N on 10 N, filtered at 10 Hz: well under 0.01)
            (mu,) = _by_gid(mus, "mu")
            w = (mu.get_xdata() >= k0) & (mu.get_xdata() <= k1)
            assert abs(float(np.nanmedian(mu.get_ydata()[w])) - logged[tr.probe_id].mu_kinetic) < 0.01
            f_leg, mu_leg = _legend(forces), _legend(mus)
            assert f_leg[0].startswith("Fn (normal") and f_leg[1].startswith("Ft (tangential") and "slip onset" in f_leg
            assert mu_leg[0].startswith("mu = Ft / Fn")
            for sym, want in (("mu_s", logged[tr.probe_id].mu_static), ("mu_k", logged[tr.probe_id].mu_kinetic)):
                (text,) = [t for t in mu_leg if t.startswith(f"{sym} = ")]
                value = text.split(" = ")[1].split(" \u00b1 ")[0]  # printed to the sd's decimals
                assert abs(float(value) - want) <= 0.5 * 10.0 ** -len(value.split(".")[1]) + 1e-12, (text, want)
            labels = _by_gid(strip, "phase")
            assert sorted(t.get_text() for t in labels) == sorted(name for name, _, _ in tr.phases)
            renderer = fig.canvas.get_renderer()
            assert not _overlaps([t.get_window_extent(renderer) for t in labels])
        finally:
            plt.close(fig)


def test_phase_labels_are_staggered_so_they_never_overlap():
    """Seven phases, four of them a few ms long (the old labels sat at each phase's start, on one
    line: "preload" over "slide", "unload" over "retract")."""
    import matplotlib.pyplot as plt

    from probe.replay.probe_results import ProbeTrace, probe_trace_figure

    ms = 10**6
    bounds = [("approach", 0, 3000), ("tare", 3000, 3010), ("contact", 3010, 3020), ("preload", 3020, 3030),
              ("slide", 3030, 6000), ("unload", 6000, 6005), ("retract", 6005, 6010)]
    t = np.arange(0, 6010, 1) * ms
    tr = ProbeTrace(7, t, np.full(len(t), 10.0), np.full(len(t), 3.0), np.full(len(t), 0.3), "test",
                    tuple((n, b * ms, e * ms) for n, b, e in bounds))
    fig = probe_trace_figure(tr)
    try:
        strip = fig.axes[0]
        labels = _by_gid(strip, "phase")
        renderer = fig.canvas.get_renderer()
        boxes = [t.get_window_extent(renderer) for t in labels]
        assert len(labels) == 7 and not _overlaps(boxes)
        assert len({round(t.get_position()[1], 6) for t in labels}) > 1  # they needed more than one row
        ax_box = strip.get_window_extent(renderer)
        assert all(ax_box.x0 <= b.x0 and b.x1 <= ax_box.x1 and ax_box.y0 <= b.y0 and b.y1 <= ax_box.y1
                   for b in boxes)
        # each label still sits over its own phase, or as near as the axes allow
        centres = [strip.transData.inverted().transform(((b.x0 + b.x1) / 2, 0))[0] for b in boxes]
        by_name = {t.get_text(): c for t, c in zip(labels, centres)}
        assert 3.0 <= by_name["tare"] <= 3.2 and by_name["approach"] < 3.0 and by_name["slide"] > 3.03
    finally:
        plt.close(fig)


def test_belief_legends_name_the_measurements_and_count_touches(session):
    import matplotlib.pyplot as plt

    from probe.replay.beliefs import belief_figures

    path, _ = session
    with open_log(path) as reader:
        msgs = [m.msg for m in reader.messages(BELIEF_TOPIC)]
        figs = list(belief_figures(reader, {}))
        rows = run_replay(reader, {}, recomputers=[BELIEFS]).comparisons
    try:
        assert [r.name for r in rows] == ["belief a after 1 touch", "belief a after 2 touches"]
        for (name, fig), m, n in zip(figs, msgs, ("1 touch", "2 touches")):
            ax = fig.axes[0]
            leg = _legend(ax)
            assert f"posterior ({n})" in leg and not any("touch(es)" in t for t in leg), leg
            assert f"measured mu: {', '.join(f'{v:.3f}' for v in m.measurements)}" in leg, leg
            assert sorted(ln.get_xdata()[0] for ln in _by_gid(ax, "measurement")) == sorted(m.measurements)
            assert not _by_gid(ax, "recomputed measurement") and not _by_gid(ax, "recomputed posterior")
    finally:
        for _, fig in figs:
            plt.close(fig)


def test_with_set_the_recomputed_measurement_is_drawn_beside_the_logged_one(session):
    """``probe.extraction.measurement=kinetic``: each touch becomes its probe's kinetic coefficient,
    which the live session logged in /probe/result (an independent record of the same value)."""
    import matplotlib.pyplot as plt

    from logs import messages as M
    from probe.replay.beliefs import belief_figures

    path, _ = session
    with open_log(path) as reader:
        kinetic = {m.msg.probe_id: m.msg.mu_kinetic for m in reader.messages("/probe/result")
                   if isinstance(m.msg, M.ProbeResult)}
        msgs = [m.msg for m in reader.messages(BELIEF_TOPIC)]
        figs = list(belief_figures(reader, {"probe.extraction.measurement": "kinetic"}))
    try:
        assert len(figs) == len(msgs) == 2
        for (_, fig), m in zip(figs, msgs):
            ax = fig.axes[0]
            want = sorted(kinetic[p] for p in m.probe_ids)
            assert want != sorted(m.measurements)  # the override changes the measurement (mu_k < mu_s here)
            assert sorted(ln.get_xdata()[0] for ln in _by_gid(ax, "recomputed measurement")) == want
            assert sorted(ln.get_xdata()[0] for ln in _by_gid(ax, "measurement")) == sorted(m.measurements)
            leg = _legend(ax)
            assert f"recomputed mu: {', '.join(f'{v:.3f}' for v in (kinetic[p] for p in m.probe_ids))}" in leg, leg
            assert _by_gid(ax, "recomputed posterior") and "recomputed (--set)" in ax.get_title()
    finally:
        for _, fig in figs:
            plt.close(fig)


def test_a_probe_that_stopped_before_the_drag_shows_its_raw_force_and_why(session):
    """Probes 0 and 1 aimed 20 mm above the surface and aborted (no_contact) before any friction
    sample: their figure has the raw F/T force over their phases and the abort from /probe/events."""
    import matplotlib.pyplot as plt

    from probe.replay.probe_results import probe_trace_figure, probe_traces

    path, _ = session
    with open_log(path) as reader:
        traces = {tr.probe_id: tr for tr in probe_traces(reader, {})}
        aborts = {m.msg.probe_id: m.msg for m in reader.messages("/probe/events") if m.msg.event == "abort"}
        raw = reader.wrench_arrays(WRENCH_TOPIC)
    for pid in (0, 1):
        tr = traces[pid]
        fig = probe_trace_figure(tr)
        try:
            _, forces, mus = fig.axes[:3]
            title = fig.axes[0].get_title(loc="left").replace("\n", " ")
            assert f"aborted in {aborts[pid].phase}: {aborts[pid].detail}" in title, title
            assert aborts[pid].phase == "contact" and aborts[pid].detail.startswith("no_contact")
            # in the air the whole time: the force stays near the tare (the rig's noise is 0.5 N)
            assert float(np.abs(tr.raw_force_n).max()) < 5.0
            lines = {g: _by_gid(forces, g) for g in ("fx", "fy", "fz", "Fn", "Ft")}
            assert all(len(lines[g]) == 1 for g in ("fx", "fy", "fz")) and not lines["Fn"] and not lines["Ft"]
            # the samples are the logged raw stream over the probe's phases, less the tare mean
            b, e = tr.phases[0][1], max(p[2] for p in tr.phases)
            n_raw = int(np.count_nonzero((raw["host_ns"] >= b) & (raw["host_ns"] <= e)))
            assert len(tr.t_ns) == n_raw > 100
            tare = [(tb, te) for name, tb, te in tr.phases if name == "tare"][0]
            in_tare = (tr.t_ns >= tare[0]) & (tr.t_ns <= tare[1])
            # minus the tare mean: the tare itself averages to zero (to rounding)
            assert np.allclose(tr.raw_force_n[in_tare].mean(axis=0), 0.0, atol=1e-9)
            assert not _by_gid(mus, "mu") and "no mu" in " ".join(t.get_text() for t in mus.texts)
        finally:
            plt.close(fig)
