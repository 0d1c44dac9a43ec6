"""extract_friction on the independent generator's traces (tests/probe/frictiongen.py, issue 19):
Fn fluctuation, short stick ramps, contact loss, late breakaway, reversal, no breakaway, the
reported sd's meaning, and wrong conventions that must raise a flag instead of a silent number.

Tolerances: at 0.05 N of noise per axis the static's reported sd is 0.001..0.003 (the stick line's
end, Fn at the slip, one or two samples of slip-point resolution); 0.006 is about 3 sd. The goals
of issue 19 (static <= 0.02 at 0.5 N) are asserted only where the figures are not noise-limited;
the full sweep is bench/bench_friction.py.
"""
from dataclasses import replace

import numpy as np
import pytest

from frictiongen import Case, generate
from probe.friction import Phase, QualityFlag, extract_friction


def _run(case: Case, *, config=None, data=None, force=False):
    g = generate(case)
    return g, extract_friction(data or g.data, config or g.config, g.target, force=force)


@pytest.mark.parametrize("seed", range(4))
def test_static_holds_under_a_fluctuating_normal_force(seed):
    # Fn 5 % at 7 Hz (+ its 2.7x harmonic): the ratio Ft/Fn is no straight line in travel, the force is
    g, r = _run(Case(0.7, 0.55, 0.05, seed=seed, fn_fluct=0.05, fn_fluct_hz=7.0, slope_deg=0.0))
    assert r.ok, r.reasons
    assert abs(r.mu_static - 0.7) <= 0.006
    assert abs(r.mu_kinetic - 0.55) <= 0.003  # kinetic se ~0.0005 here; ripple + tare
    assert r.slip_onset_travel_m == pytest.approx(g.slip_travel_m, abs=5e-5)  # within 5 samples


@pytest.mark.parametrize("seed", range(3))
def test_short_stick_ramp_of_a_stiff_tip(seed):
    # 3000 N/m at mu_s 0.15: the ramp is 0.5 mm = 50 samples long
    g, r = _run(Case(0.15, 0.12, 0.05, seed=seed, kt_n_m=3000.0))
    assert g.slip_travel_m < 6e-4
    assert r.ok, r.reasons
    assert abs(r.mu_static - 0.15) <= 0.006


@pytest.mark.parametrize("length_mm", [1.0, 5.0, 10.0, 15.0])
def test_contact_loss_is_flagged_with_its_span(length_mm):
    start = 12.0 if length_mm < 15 else 8.0
    g, r = _run(Case(0.5, 0.4, 0.5, seed=7, contact_loss_mm=(start, length_mm), kt_n_m=1500.0))
    assert r.flags & QualityFlag.CONTACT_LOST and r.measurement is None
    (why,) = [s for s in r.reasons if s.startswith("contact_lost")]
    lo, hi = (float(v) for v in why.split(" over ")[1].split(" mm")[0].split(".."))
    # the reported span is the gap (0.3 mm edges, the filter smears the rest by ~0.3 mm)
    assert lo == pytest.approx(start, abs=0.7) and hi == pytest.approx(start + length_mm, abs=0.7)
    # re-loading after the gap is not steady sliding: nothing steady from the gap to one stick-ramp
    # length past it (mu_s Fn / kt = 0.5 x 10 N / 1500 N/m = 3.3 mm)
    steady_x = r.travel_m[r.phase == Phase.STEADY]
    assert len(steady_x) > 100
    assert not np.any((steady_x >= lo * 1e-3) & (steady_x <= hi * 1e-3 + 3.3e-3))


def test_late_breakaway_is_flagged_not_moved_early():
    for seed, nz in ((0, 0.05), (1, 0.5), (2, 1.5)):
        g, r = _run(Case(1.0, 0.8, nz, seed=seed, slip_at_mm=28.0, fn_fluct=0.01))
        assert r.flags & QualityFlag.NO_SLIP and r.measurement is None, (seed, r.reasons)
        (why,) = [s for s in r.reasons if s.startswith("no_slip")]
        assert "breakaway at" in why and "leaves only" in why
        # the slip point is not placed early (the old search stopped 3 mm before the end)
        assert r.slip_onset_travel_m == pytest.approx(g.slip_travel_m, abs=3e-4)


def test_reversed_drag_is_direction_inconsistent():
    g, r = _run(Case(0.5, 0.4, 0.5, seed=3, reverse_at_mm=15.0))
    assert r.flags & QualityFlag.DIRECTION_INCONSISTENT
    assert any("reversed" in s and "15.0 mm back" in s for s in r.reasons), r.reasons
    assert not any("-" in s.split(":")[1].split("mm")[0] for s in r.reasons if s.startswith("no_slip"))


def test_no_breakaway_does_not_talk_about_a_peak():
    # 36 mm of stick (34 mm at the 1 % Fn dips) for a 30 mm drag
    g, r = _run(Case(0.9, 0.7, 0.5, seed=2, kt_n_m=250.0, fn_fluct=0.01))
    assert not g.slip_travel_m < 0.0299  # it lets go only when unloaded at the end of the drag
    assert r.flags & QualityFlag.NO_SLIP
    (why,) = [s for s in r.reasons if s.startswith("no_slip")]
    assert "no breakaway" in why and "after the peak" not in why


def test_reported_sd_covers_the_error():
    # 12 probes over the hard generator at 0.5 N: the +-2 sd interval must hold the truth nearly
    # always (95 % expected; 10 of 12 allows for two misses, the binomial 98th percentile)
    zs, zk = [], []
    for s in range(12):
        c = Case((0.15, 0.4, 0.7, 1.0)[s % 4], (0.12, 0.3, 0.55, 0.8)[s % 4], 0.5, seed=900 + s)
        _, r = _run(c)
        zs.append(abs(r.mu_static - c.mu_s) / r.mu_static_sd)
        zk.append(abs(r.mu_kinetic - c.mu_k) / r.mu_kinetic_se)
    assert np.sum(np.array(zs) <= 2) >= 10 and np.sum(np.array(zk) <= 2) >= 10, (zs, zk)
    # and not absurdly wide: the median |error| is at least a fifth of the sd
    assert np.median(zs) > 0.2 and np.median(zk) > 0.2


def test_the_builtin_sensor_in_the_base_frame():
    for seed in range(3):
        c = Case(0.7, 0.55, 1.5, seed=seed, sensor="ur", kt_n_m=800.0)
        _, r = _run(c)
        assert r.ok, r.reasons
        assert r.sample_rate_hz == pytest.approx(500.0, rel=0.01)
        assert abs(r.mu_static - 0.7) <= 3 * r.mu_static_sd
        assert abs(r.mu_kinetic - 0.55) <= 3 * r.mu_kinetic_se


# ---------------------------------------------------------------- conventions (docs/probe.md)

TILTED = dict(mass_kg=1.0, post_tare_tilt_deg=8.0)  # a 1 kg tool, the second tare 8 deg tilted


def test_right_gravity_convention_passes_the_two_tilt_tare_check():
    _, r = _run(Case(0.5, 0.4, 0.05, seed=4, **TILTED))
    assert r.ok, r.reasons


@pytest.mark.parametrize("what", ["wrong gravity sign", "tool mass 0"])
def test_a_gravity_error_shows_as_a_tare_inconsistency(what):
    # 9.81 N x sin(8 deg) = 1.37 N between the two tares with no compensation, twice that with the
    # wrong sign; drift accounts for < 0.3 N
    if what == "tool mass 0":
        g = generate(Case(0.5, 0.4, 0.05, seed=4, **TILTED))
        r = extract_friction(g.data, g.config.with_overrides({"tool.mass_kg": 0.0}), g.target)
    else:
        _, r = _run(Case(0.5, 0.4, 0.05, seed=4, gravity_sign=-1.0, **TILTED))
    assert r.flags & QualityFlag.TARE_INCONSISTENT and r.measurement is None
    assert any("tare windows' force biases differ" in s for s in r.reasons)


def test_a_negated_wrench_is_no_contact_with_the_reason():
    g = generate(Case(0.5, 0.4, 0.05, seed=4))
    r = extract_friction(replace(g.data, wrench=-g.data.wrench), g.config, g.target)
    assert r.flags & QualityFlag.NO_CONTACT
    assert any("force ON the tool" in s for s in r.reasons)


def test_an_inverted_sensor_rotation_is_flagged():
    # sensor_rotvec_rad maps sensor axes into the tool frame; its inverse turns the friction force away
    g = generate(Case(0.5, 0.4, 0.05, seed=5))
    inv = [-v for v in g.config.tool.sensor_rotvec_rad]
    assert np.linalg.norm(inv) > 2.0  # this seed's sensor is turned by more than 110 deg
    r = extract_friction(g.data, g.config.with_overrides({"tool.sensor_rotvec_rad": inv}), g.target)
    assert r.flags & QualityFlag.DIRECTION_INCONSISTENT and r.measurement is None


def test_wrench_status_must_be_one_per_sample():
    g = generate(Case(0.5, 0.4, 0.05, seed=4))
    bad = replace(g.data, wrench_status=np.zeros(3, np.uint32))  # e.g. only the logged non-OK statuses
    with pytest.raises(ValueError, match="one status per wrench sample"):
        extract_friction(bad, g.config, g.target)


# ---------------------------------------------------------------- the estimators (issue 19, second round)

def test_fn_at_the_slip_follows_a_fluctuation_a_low_pass_cuts():
    # a force controller's 4 % fluctuation at 7.3 Hz with its 2.7x harmonic (19.7 Hz), 3 s at 1 kHz:
    # a 10 Hz low-pass (the display filter) cuts the harmonic and passes noise; the DCT threshold keeps
    # the lines. Over 60 noise draws at 1.5 N the DCT's rms error must be clearly below the low-pass's
    # (measured 0.10 vs 0.19 N; the rms of 60 draws scatters by ~10 %), and its sd must track its
    # error (rms z measured 0.9; 0.6..1.5 allows for the draws)
    from scipy.signal import butter, sosfiltfilt

    from probe.friction import _fn_at_slip

    fs, n, k = 1000.0, 3000, 700
    t = np.arange(n) / fs
    true = 10.0 * (1 + 0.04 * np.sin(2 * np.pi * 7.3 * t + 0.3) + 0.04 / 3 * np.sin(2 * np.pi * 19.71 * t + 1.0))
    sos = butter(4, 10.0, fs=fs, output="sos")
    rng = np.random.default_rng(2)
    e, z, e_lp = [], [], []
    for _ in range(60):
        y = true + 1.5 * rng.standard_normal(n)
        v, sd = _fn_at_slip(y, k, 1.5)
        e.append(v - true[k])
        z.append((v - true[k]) / sd)
        e_lp.append(sosfiltfilt(sos, y)[k] - true[k])
    rms = float(np.sqrt(np.mean(np.square(e))))
    assert rms < 0.75 * float(np.sqrt(np.mean(np.square(e_lp))))
    assert 0.6 <= float(np.sqrt(np.mean(np.square(z)))) <= 1.5


def test_kinetic_estimate_is_efficient_honest_and_robust():
    from scipy.signal import butter, sosfiltfilt

    from probe.friction import _kinetic_level

    # 2,500 steady samples at 1 kHz (25 mm at 10 mm/s), mu 0.5 at 10 N with 3 % Fn fluctuation, 1.5 N
    # white noise on both axes: the white-noise bound is 1.5 sqrt(1 + 0.5^2) / 10 / sqrt(2500) = 0.00335
    fs, m = 1000.0, 2500
    x = np.arange(m) * 1e-5
    fn0 = 10.0 * (1 + 0.03 * np.sin(2 * np.pi * 4.0 * np.arange(m) / fs))
    sos = butter(4, 10.0, fs=fs, output="sos")
    rng = np.random.default_rng(3)
    err, med, z = [], [], []
    for _ in range(100):
        fnr = fn0 + 1.5 * rng.standard_normal(m)
        f = 0.5 * fn0 + 1.5 * rng.standard_normal(m)
        mu, se = _kinetic_level(x, f, fnr, float(np.median(f / fnr)), 0.0)
        err.append(mu - 0.5)
        z.append((mu - 0.5) / se)
        med.append(float(np.median(sosfiltfilt(sos, f) / sosfiltfilt(sos, fnr))) - 0.5)  # the old estimator
    sd = float(np.std(err))
    assert sd <= 1.15 * 0.00335  # within the draws' scatter (7 % for 100) of the bound
    assert sd < float(np.std(med))  # better than the median of the filtered ratio (measured 6 %)
    assert 0.8 <= float(np.sqrt(np.mean(np.square(z)))) <= 1.25  # the se means what it says
    # spikes: 2 % of the samples 40 N off move the mean by 0.08; the Huber estimate by about 2 se
    fnr = fn0 + 1.5 * rng.standard_normal(m)
    f = 0.5 * fn0 + 1.5 * rng.standard_normal(m)
    clean, se = _kinetic_level(x, f, fnr, 0.5, 0.0)
    f[::50] += 40.0
    spiky, _ = _kinetic_level(x, f, fnr, float(np.median(f / fnr)), 0.0)
    assert f.sum() / fnr.sum() - clean > 0.07
    assert abs(spiky - clean) <= 3 * se


def test_the_rest_before_the_drag_pins_the_stick_line_but_is_not_stick():
    # a stiff tip (2500 N/m at mu_s 0.15: 0.6 mm of ramp, ~80 samples with the start's acceleration) at
    # 0.5 N: the 200 samples of the rest under load (load.settle_s) before the drag fix the line's
    # intercept; they stay OUTSIDE the drag's phases (the logged trace is the drag's) and n_stick counts
    # the drag's stick samples only
    errs = []
    for seed in range(6):
        g, r = _run(Case(0.15, 0.12, 0.5, seed=seed, kt_n_m=2500.0, slope_deg=0.0))
        assert r.ok, r.reasons
        d0, d1 = g.data.drag_window_ns
        assert not np.any(r.phase[(r.t_ns < d0) | (r.t_ns > d1)] != Phase.OUTSIDE)
        assert r.n_stick == np.count_nonzero((r.phase == Phase.STICK) | (r.phase == Phase.SLIP_ONSET)) < 150
        errs.append(abs(r.mu_static - 0.15) / r.mu_static_sd)
    assert max(errs) <= 3.0  # the short ramp's error is what its sd says
