"""probe.precision: the noise floor of a probe and the settings that reach a precision goal. The
model is checked against the extraction itself on the independent generator's traces
(tests/probe/frictiongen.py), not against its own constants."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from frictiongen import generate, sweep_cases
from probe.config import ProbeConfig
from probe.friction import extract_friction
from probe.precision import Envelope, Goals, predict, recommend


def _median_sd(row: str, n: int, **settings):
    cases = dict(sweep_cases(n))[row]
    sds = []
    for c in cases:
        g = generate(dataclasses.replace(c, **settings))
        r = extract_friction(g.data, g.config, g.target, force=True)
        sds.append(r.mu_static_sd)
    return float(np.median(sds)), g.config


@pytest.mark.parametrize("row, mu_s, noise, rate", [
    ("0.15 0.12 ft 0.50", 0.15, 0.5, 1000.0),  # a short stick ramp: the ramp term
    ("1.00 0.80 ft 1.50", 1.0, 1.5, 1000.0),   # a long one: the Fn-at-slip term
])
def test_the_static_noise_floor_matches_what_the_extraction_reports(row, mu_s, noise, rate):
    measured, cfg = _median_sd(row, 8)
    # the row's own coefficient, the stiffest tip of the generator's range (the envelope's worst case)
    predicted = predict(noise, rate, cfg, Envelope(mu_s, mu_s, 1.0, 3000.0)).static_sd
    # the generator draws the tip from 300-3000 N/m, so the median probe is softer than the envelope:
    # the prediction may be high, never far low (measured on these 8 seeds: 0.94 and 1.37 times)
    assert 0.75 * measured <= predicted <= 1.6 * measured, (predicted, measured)


def test_slower_drags_and_longer_tares_are_predicted_more_precise():
    cfg = ProbeConfig()
    p0 = predict(1.5, 1000.0, cfg)
    slow = dataclasses.replace(cfg, drag=dataclasses.replace(cfg.drag, speed_mm_s=4.0))
    long_tare = dataclasses.replace(cfg, tare=dataclasses.replace(cfg.tare, duration_s=3.0))
    assert predict(1.5, 1000.0, slow).static_sd < p0.static_sd
    assert predict(1.5, 1000.0, long_tare).kinetic_se < p0.kinetic_se
    assert predict(1.5, 1000.0, slow).seconds == pytest.approx(2 * 1.0 + 30.0 / 4.0)


def test_recommend_keeps_a_quiet_sensor_at_the_defaults_and_slows_a_noisy_one():
    cfg = ProbeConfig()
    quiet = recommend(0.05, 1000.0, cfg)
    assert quiet.met and quiet.overrides == {}
    noisy = recommend(0.5, 1000.0, cfg, Goals(0.02, 0.01))
    assert noisy.met and noisy.overrides.get("drag.speed_mm_s", 10.0) < 10.0
    assert noisy.prediction.meets(Goals(0.02, 0.01))
    # what it recommends, the extraction bears out on the generator's hardest row at 0.5 N
    measured, _ = _median_sd("0.15 0.12 ft 0.50", 8, speed_mm_s=noisy.overrides["drag.speed_mm_s"],
                             tare_s=noisy.overrides.get("tare.duration_s", 1.0))
    assert 2.5 * measured <= 0.02
    # an impossible goal is said to be missed, with the closest settings
    far = recommend(1.5, 500.0, cfg, Goals(0.001, 0.001))
    assert not far.met and far.overrides


def test_bad_noise_and_goals_are_value_errors():
    with pytest.raises(ValueError, match="noise"):
        predict(0.0, 1000.0, ProbeConfig())
    with pytest.raises(ValueError, match="rate"):
        predict(0.5, float("nan"), ProbeConfig())
    with pytest.raises(ValueError, match="goal static"):
        Goals(-1.0, 0.01)
