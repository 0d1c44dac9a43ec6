"""The value of one touch (estimator.plan): the quadrature against Monte Carlo of the same model, the
weights, the ranking it gives, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from estimator import MaterialTable, RegionBelief
from estimator.plan import class_entropy, decision_error, psi_nodes, touch_value


@pytest.fixture(scope="module")
def table():
    return MaterialTable.friction_rubber()


def onehot(table, name, n=5.0):
    a = np.ones(table.k)
    a[table.index(name)] += n
    return a


def test_decision_error_by_hand():
    # mean below T: wrong when psi >= T (1 - P); mean above: wrong when psi < T (P)
    np.testing.assert_allclose(decision_error([0.7, 0.7, 0.2], [0.2, 0.3, 0.3], 0.25), [0.3, 0.7, 0.2])


def _touched_by_simulation(table, belief, n, rng):
    """``n`` draws of the belief after one touch: the class from the belief's posterior, the measurement
    from that class's Student-t predictive (spec: df 2 beta, loc tau, scale^2 gamma (kappa + 1) /
    (beta kappa)), clipped to the valid range, then the touch."""
    p = belief.class_probs()[0]
    tau, kappa, beta, gamma = (np.broadcast_to(a, (1, table.k))[0] for a in belief.nig_params())
    z = rng.choice(table.k, size=n, p=p)
    scale = np.sqrt(gamma * (kappa + 1) / (beta * kappa))
    psi = stats.t.rvs(df=2 * beta[z], loc=tau[z], scale=scale[z], random_state=rng)
    lo, hi = table.valid_range
    psi = np.clip(psi, lo, hi)
    return belief[np.zeros(n, dtype=np.int64)].touch(psi)


def _monte_carlo(table, belief, threshold, n, rng):
    """Expected decision error after one touch, by simulation."""
    after = _touched_by_simulation(table, belief, n, rng)
    return float(np.mean(decision_error(after.prob_below(threshold), after.mean(), threshold)))


@pytest.mark.parametrize("vision", ["snow", "plastic", "rubber"])
def test_expected_error_after_a_touch_matches_monte_carlo(table, vision):
    b = RegionBelief.from_vision(table, onehot(table, vision)[None, :])
    tv = touch_value(b, [0], 0.25, 1)
    mc = _monte_carlo(table, b, 0.25, 40_000, np.random.default_rng(3))
    # MC sd <= 0.5 / sqrt(40000) = 0.0025: 4 sd
    assert tv.err_after[0] == pytest.approx(mc, abs=0.01)
    # the predictive of the measurement integrates to the belief's mean (quadrature accuracy)
    assert tv.psi_mean[0] == pytest.approx(float(b.mean()[0]), abs=2e-3)
    now = decision_error(b.prob_below(0.25), b.mean(), 0.25)[0]
    assert tv.err_now[0] == pytest.approx(now)


def test_an_ambiguous_region_is_worth_more_than_a_certain_one(table):
    # plastic (0.311 +- 0.045) is near the 0.25 threshold: a touch tells; rubber (0.616) is far from it
    b = RegionBelief.from_vision(table, np.stack([onehot(table, "plastic"), onehot(table, "rubber", 500)]))
    tv = touch_value(b, [0, 1], 0.25, 2)
    assert tv.gain[0] > 0.02  # about 0.16 -> 0.12 wrong: P(psi < 0.25) of plastic is ~0.16
    # rubber with 500 labels: the 7 other classes keep 1/507 each, ice and plastic ~0.004 below 0.25
    assert abs(tv.gain[1]) < 0.005
    assert tv.gain[0] > 5 * abs(tv.gain[1])


def test_weights_stand_for_repeated_voxels(table):
    a = np.stack([onehot(table, "plastic"), onehot(table, "snow"), onehot(table, "snow")])
    b = RegionBelief.from_vision(table, a)
    listed = touch_value(b, [0, 0, 0], 0.25, 1)
    weighted = touch_value(b[np.array([0, 1])], [0, 0], 0.25, 1, [1.0, 2.0])
    np.testing.assert_allclose(weighted.gain, listed.gain, rtol=1e-12)
    np.testing.assert_allclose(weighted.n_voxels, [3.0])


def test_touched_voxels_use_their_history(table):
    # a plastic-looking voxel already touched at 0.20 twice is nearly decided: a third touch is worth less
    b0 = RegionBelief.from_vision(table, onehot(table, "plastic")[None, :])
    b2 = b0.touch(0.20).touch(0.20)
    g0 = touch_value(b0, [0], 0.25, 1).gain[0]
    g2 = touch_value(b2, [0], 0.25, 1).gain[0]
    assert g2 < g0


def test_psi_nodes_cover_the_classes(table):
    x, w = psi_nodes(table, 48)
    lo, hi = table.valid_range
    assert x[0] <= max(lo, min(table.mean - 4 * table.std)) and x[-1] >= min(hi, max(table.mean + 4 * table.std))
    # trapezoid weights integrate a constant over the span exactly
    assert w.sum() == pytest.approx(x[-1] - x[0])


def test_bad_input(table):
    b = RegionBelief.from_vision(table, np.ones((2, table.k)))
    with pytest.raises(ValueError, match="group ids"):
        touch_value(b, [0, 2], 0.25, 2)
    with pytest.raises(ValueError, match="one entry per listed voxel"):
        touch_value(b, [0], 0.25, 1)
    with pytest.raises(ValueError, match="weight"):
        touch_value(b, [0, 0], 0.25, 1, [1.0, -1.0])
    with pytest.raises(ValueError, match="quadrature"):
        psi_nodes(table, 2)


# ----------------------------------------------------------------------------- the class-information term

def test_class_entropy_by_hand():
    # uniform over 4: ln 4; certain: 0; (1/2, 1/2): ln 2
    np.testing.assert_allclose(class_entropy([[0.25] * 4, [1.0, 0, 0, 0], [0.5, 0.5, 0, 0]]),
                               [np.log(4), 0.0, np.log(2)], atol=1e-15)


@pytest.mark.parametrize("vision", ["snow", "wood"])
def test_expected_class_entropy_reduction_matches_monte_carlo(table, vision):
    b = RegionBelief.from_vision(table, onehot(table, vision)[None, :])
    tv = touch_value(b, [0], 0.25, 1, class_weight=1.0)
    after = _touched_by_simulation(table, b, 40_000, np.random.default_rng(5))
    want = float(class_entropy(b.class_probs())[0]) - float(np.mean(class_entropy(after.class_probs())))
    # the entropy of 8 classes is within [0, ln 8 = 2.08]; its MC sd over 40,000 draws is below
    # 2.08 / 2 / sqrt(40000) ~ 0.005: 0.02 is 4 sd
    assert tv.class_gain[0] == pytest.approx(want, abs=0.02)
    assert tv.class_gain[0] > 0.05  # a touch tells about the class (an ambiguous 5-label prior)
    # the gain is the decision's plus the weighted class term; the decision fields are unchanged
    plain = touch_value(b, [0], 0.25, 1)
    assert tv.gain[0] == pytest.approx(plain.gain[0] + tv.class_gain[0], rel=1e-12)
    assert tv.err_after[0] == plain.err_after[0] and not plain.class_gain.any()


def test_class_weight_bad_input(table):
    b = RegionBelief.from_vision(table, onehot(table, "snow")[None, :])
    for w in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="class_weight"):
            touch_value(b, [0], 0.25, 1, class_weight=w)
    from estimator.map.plan import PlanConfig

    with pytest.raises(ValueError, match="class_weight"):
        PlanConfig(class_weight=-1.0)
