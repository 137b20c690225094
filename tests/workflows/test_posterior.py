"""The posterior calibration's machinery (twin/workflows/calibrate/posterior.py) and whether its
uncertainty is honest (coverage.py): on a synthetic truth the 90 % intervals hold the hidden
values, and the predictive intervals the left-out numbers, at about the nominal rate. The full
check is `python -m twin.workflows.calibrate.coverage --trials 40` (docs/calibrate.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("emcee")
pytest.importorskip("sklearn")

from twin.workflows.calibrate import coverage, posterior  # noqa: E402


def test_split_rhat_is_one_for_mixed_chains_and_large_for_stuck_ones():
    rng = np.random.default_rng(0)
    mixed = rng.normal(size=(400, 8, 2))
    assert np.all(np.abs(posterior.split_rhat(mixed) - 1.0) < 0.02)
    stuck = mixed + np.arange(8)[None, :, None]            # every walker in its own place
    assert np.all(posterior.split_rhat(stuck) > 1.5)


def test_the_likelihood_prefers_the_truth_and_widens_with_the_discrepancy():
    sp, f = coverage.stand_in(3)
    truth = np.array([0.3, 0.6, 0.4])
    published = {c: {m: v for m, v in got.items() if m in posterior.FAMILIES} for c, got in f(truth).items()}
    prob = posterior.Problem({**sp, "targets": published})
    X = np.random.default_rng(1).uniform(size=(40, 3))
    rows = [prob.row(f(u)) for u in X]
    emu = posterior.Emulator(X, np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
    z = lambda u, s: np.concatenate([u, [math.log(s), math.log(s)]])
    at_truth, away = posterior.log_posterior(prob, emu, np.array([z(truth, 0.05), z(truth + 0.3, 0.05)]))
    assert at_truth > away
    outside = posterior.log_posterior(prob, emu, np.array([z(np.array([1.2, 0.5, 0.5]), 0.05), z(truth, 0.9)]))
    assert np.all(np.isneginf(outside))                    # outside the prior box, or sigma beyond its range


def test_coverage_on_a_synthetic_truth_is_near_nominal():
    c = coverage.coverage(5, seed=0, design_n=25, round_n=15, walkers=24, steps=600)
    assert c["parameter_intervals"] == 15 and c["predictions"] == 10
    # 90 % nominal: of 15 intervals at least 10 (P < 1 % for an honest posterior to fall below),
    # which an overconfident posterior (no discrepancy term) does not reach
    assert c["parameter_coverage"] >= 10 / 15 and c["prediction_coverage"] >= 6 / 10


def test_stuck_walkers_are_dropped_and_the_rest_kept():
    rng = np.random.default_rng(2)
    lp = rng.normal(-20.0, 1.0, size=(500, 12))
    lp[:, 3] -= 40.0                                       # one walker stuck far below the others
    keep = posterior.live_walkers(lp)
    assert keep.sum() == 11 and not keep[3]
