"""`hevtwin modes`: the modes along the start, their check against Exudyn, the Campbell crossings."""
import math

import numpy as np
import pytest

from twin import api, parameters
from twin.workflows.cli import main
from twin.workflows.modes import modes as M

SC = api.load_scenario("scenarios/baseline.toml")


@pytest.mark.parametrize("locked", [True, False])
def test_the_numpy_modes_are_exudyns(locked):
    f_exu = M.exudyn_undamped_Hz(SC, locked)
    f_np = M.undamped_Hz(parameters.build(SC), carrier_locked=locked, tds_stuck=True)
    assert len(f_exu) == len(f_np) >= 2
    np.testing.assert_allclose(f_exu, f_np, rtol=1e-6)


def test_modes_of_each_state_are_physical():
    p = parameters.build(SC)
    got = {name: M.modes(p, **kw) for name, kw in M.STATES}
    for ms in got.values():
        for m in ms:
            assert 0.0 < m.zeta < 1.0 and sum(m.share.values()) == pytest.approx(1.0)
    # the damper's second stage is stiffer: the crank's mode on it rises
    s1, s2 = (got[name][0] for name, _ in M.CRANKING)
    assert s2.f_Hz > s1.f_Hz and s1.share["engine"] > 0.5 and s2.share["engine"] > 0.5
    # with no damping the damped frequency is the undamped one
    und = M.undamped_Hz(p, carrier_locked=False, tds_stuck=False, tds_stage=1)
    assert s1.f_Hz == pytest.approx(und[0] * math.sqrt(1.0 - s1.zeta ** 2), rel=0.05)


def test_a_free_ring_down_rings_at_the_linear_models_frequency():
    """The time-domain Exudyn model, damper twisted inside its first stage and let go, rings at the
    numpy model's damped frequency of the crank-on-damper mode within 2 % (measured: 0.5 %)."""
    f_td, f_np = M.ring_down_Hz(SC)
    assert 3.0 < f_np < 15.0
    assert f_td == pytest.approx(f_np, rel=0.02)


def test_crossings_and_passage_on_a_ramp():
    assert M.crossings([10.0], 400.0) == [(4, 10.0, 150.0), (2, 10.0, 300.0)]
    assert M.crossings([10.0], 200.0) == [(4, 10.0, 150.0)]
    t = np.arange(0.0, 2.0, 1e-3)
    w = np.maximum(0.0, 1000.0 * (t - 0.5)) / M.RPM  # at rest, then 1000 rpm/s from 0.5 s
    first, dwell = M.passage(t, w, 400.0, (0.0, 2.0))  # the mean speed: the ramp, away from its kink
    assert first == pytest.approx(0.9, abs=3e-3)
    assert dwell == pytest.approx(0.08, abs=3e-3)    # ±10 % of 400 rpm at 1000 rpm/s
    assert M.passage(t, w, 5000.0, (0.0, 2.0)) == (None, 0.0)


def test_the_command_writes_its_report(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["modes", "scenarios/baseline.toml", "--out", str(out)]) == 0
    for name in ("modes.md", "modes.html", "modes.csv", "campbell.png", "mode_shapes.png"):
        assert (out / name).is_file()
    md = (out / "modes.md").read_text()
    assert "Campbell diagram" in md and "cranking, damper stage 2" in md
    assert "order 4 crosses" in capsys.readouterr().out
