"""The multiplicity correction and the sign-flip test, against hand computations and enumeration."""

import itertools

import numpy as np
import pytest

from probgrasp.decisions import COSTS, PAYS, UNDECIDED, bootstrap_means, decision, holm, percentile_interval, sign_flip_pvalues


def test_holm_by_hand():
    # sorted: 0.005 * 4 = 0.02, 0.01 * 3 = 0.03, 0.03 * 2 = 0.06, 0.04 * 1 = 0.04 -> kept monotone at 0.06
    assert holm([0.01, 0.04, 0.03, 0.005]).tolist() == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]).tolist() == pytest.approx([1.0, 1.0])  # capped at 1
    assert holm([0.02]).tolist() == [0.02] and len(holm([])) == 0  # a family of one is uncorrected


def test_holm_rejects_no_more_than_uncorrected_and_no_less_than_bonferroni():
    p = np.random.default_rng(3).uniform(0, 0.1, size=20)
    adjusted = holm(p)
    assert (adjusted >= p).all() and (adjusted <= np.minimum(1, 20 * p)).all()


def test_sign_flip_matches_the_exact_enumeration():
    d = np.array([[1.0], [2.0], [0.5], [1.5], [-0.5], [1.0], [0.0], [2.0]])
    observed = abs(d.mean())
    patterns = np.array(list(itertools.product([-1.0, 1.0], repeat=len(d))))
    exact = float((np.abs(patterns @ d[:, 0] / len(d)) >= observed - 1e-12).mean())
    assert sign_flip_pvalues(d, 20000, seed=1)[0] == pytest.approx(exact, abs=0.01)


def test_sign_flip_edge_cases():
    assert sign_flip_pvalues(np.zeros((12, 2)), 500, seed=0).tolist() == [1.0, 1.0]  # no difference at all
    p = sign_flip_pvalues(np.ones((40, 1)), 999, seed=0)[0]
    assert p == pytest.approx(1 / 1000, abs=2e-3)  # only the observed pattern (and its mirror, 2^-39) reach it


def test_corrected_intervals_widen_with_the_level():
    d = np.random.default_rng(0).normal(0.3, 1.0, size=(60, 1))
    means = bootstrap_means(d, 4000, seed=2)
    narrow, wide = percentile_interval(means, 0.95)[0], percentile_interval(means, 1 - 0.05 / 10)[0]
    assert wide[0] < narrow[0] < d.mean() < narrow[1] < wide[1]


def test_decision_labels():
    assert decision(-0.3, 0.01) == PAYS and decision(0.3, 0.01) == COSTS
    assert decision(-0.3, 0.2) == UNDECIDED and decision(0.0, 0.0) == UNDECIDED
