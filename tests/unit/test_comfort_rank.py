"""The study report's comparison of the comfort indexes with j_max."""
import math

import pytest

from twin.workflows.runs.stats import spearman
from twin.workflows.study import comfort_rank as cr


def test_spearman_of_monotone_and_reversed_orders():
    assert spearman([1, 2, 3, 4], [10, 20, 35, 90]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [9, 5, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert math.isnan(spearman([1, 2, 3], [5, 5, 5]))
    assert spearman([1, 2, 2, 3], [1, 2, 2, 3]) == pytest.approx(1.0)      # ties


def test_agreement_names_each_indexs_smoothest_value_and_skips_runs_without_a_value():
    values = ["a", "b", "c", "d"]
    rows = [{"j_max": 50.0, "a_w_rms": 0.3, "vdv": 0.5}, {"j_max": 40.0, "a_w_rms": 0.1, "vdv": 0.4},
            {"j_max": 60.0, "a_w_rms": 0.2, "vdv": 0.6}, {"j_max": None, "a_w_rms": 0.0, "vdv": 0.0}]
    got = cr.agreement(values, rows)
    assert got["n"] == 3
    assert (got["smoothest_j_max"], got["smoothest_a_w_rms"], got["smoothest_vdv"]) == ("b", "b", "b")
    assert got["rho_vdv"] == pytest.approx(1.0) and got["rho_a_w_rms"] == pytest.approx(0.5)
    assert cr.agreement(values[:2], rows[:2]) is None
