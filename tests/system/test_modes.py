"""Natural frequencies of the Exudyn model equal an independent numpy eigen-solution."""
import numpy as np
import pytest

from bodies.layout import N_DOF
from twin import assembly as S, linear, parameters
from twin.plant import ExudynPlant
from twin.scenario import Scenario


def exudyn_frequencies(b1_pressure_Pa):
    sc = Scenario.from_dict({})
    p = parameters.build(sc)
    eng = S.make_engine(sc, p.engine)
    z = np.zeros(N_DOF)
    plant = ExudynPlant(p, eng, 0.004, 0.004, z, z, (0.0, 0.0), b1_pressure_Pa)
    plant.mbs.Assemble()
    f, _ = plant.mbs.ComputeODE2Eigenvalues(computeComplexEigenvalues=False, useAbsoluteValues=True,
                                            convert2Frequencies=True)
    return p, np.sort(np.asarray(f))


@pytest.mark.parametrize("locked", [True, False])
def test_low_modes_match_numpy(locked):
    """Brake B1 applied (locked, sticking) or released; the TDS washers stick at rest."""
    p, f_exu = exudyn_frequencies(1.0e6 if locked else 0.0)
    f_np = linear.undamped_frequencies_Hz(p, carrier_locked=locked, tds_stuck=True)
    n_rigid = 1 if locked else 2
    assert np.all(f_exu[:n_rigid] < 1e-2) and np.all(f_np[:n_rigid] < 1e-2)
    low = slice(n_rigid, n_rigid + 5)
    np.testing.assert_allclose(f_exu[low], f_np[low], rtol=1e-6)
    # all modes, mesh modes included
    np.testing.assert_allclose(f_exu[n_rigid:], f_np[n_rigid:], rtol=1e-6)


def test_driveline_modes_in_expected_band():
    """docs/model.md §11: carrier-locked ≈ 6–10 Hz, carrier-free ≈ 7 and 25 Hz (washers slipping);
    mesh modes in the kHz range."""
    p = parameters.build(Scenario.from_dict({}))
    locked = linear.undamped_frequencies_Hz(p, carrier_locked=True)
    free = linear.undamped_frequencies_Hz(p, carrier_locked=False)
    assert 4 < locked[1] < 12 and 4 < locked[2] < 14
    assert 4 < free[2] < 12 and 15 < free[3] < 35
    assert free[-1] > 2000


def test_separate_mesh_items_equal_the_fused_one():
    """Twelve 3-coordinate mesh items give the same eigenfrequencies and the same run as their sum."""
    from twin import api
    sc = Scenario.from_dict({})
    p = parameters.build(sc)
    eng = S.make_engine(sc, p.engine)
    z = np.zeros(N_DOF)
    freqs = []
    for fuse in (True, False):
        plant = ExudynPlant(p, eng, 0.004, 0.004, z, z, (0.0, 0.0), 1e6, fuse_meshes=fuse)
        assert len(plant.mesh_objects) == (1 if fuse else 12)
        plant.mbs.Assemble()
        f, _ = plant.mbs.ComputeODE2Eigenvalues(computeComplexEigenvalues=False, useAbsoluteValues=True,
                                                convert2Frequencies=True)
        freqs.append(np.sort(np.asarray(f)))
    np.testing.assert_allclose(freqs[0][1:], freqs[1][1:], rtol=1e-9)
    short = {"engine.model": "mean", "simulation.end_time_s": 0.5}
    a = api.run("scenarios/baseline.toml", short).metrics
    b = api.run("scenarios/baseline.toml", {**short, "solver.fuse_meshes": False}).metrics
    assert b["j_max"] == pytest.approx(a["j_max"], rel=1e-6)
