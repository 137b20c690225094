"""Gear set: the lumped meshes reduce to the lever ratios in the rigid limit."""
import numpy as np
import pytest
import scipy.linalg as sla

from bodies import datafile, gearset
from bodies.layout import GEARSET_DOFS, INDEX
from twin import linear, parameters
from twin.scenario import Scenario

GEO = gearset.geometry(datafile.load("gearset"))


def test_ratios_to_three_decimals():
    assert round(GEO.i1, 3) == -3.179
    assert round(GEO.i2, 3) == 2.342


def test_zero_mesh_deflection_gives_lever_relations():
    """The null space of the 12 stacked mesh Jacobians (gear-set DOFs) is 2-dimensional
    and every vector in it obeys w_S1 = i1·w_R + (1-i1)·w_C and w_S2 = i2·w_R + (1-i2)·w_C."""
    G = np.array([g for _, g in gearset.mesh_jacobians(GEO)])
    cols = [INDEX[d] for d in GEARSET_DOFS]
    null = sla.null_space(G[:, cols])
    assert null.shape[1] == 2
    for v in null.T:
        w = dict(zip(GEARSET_DOFS, v))
        assert w["sun1"] == pytest.approx(GEO.i1 * w["ring"] + (1 - GEO.i1) * w["carrier"], abs=1e-12)
        assert w["sun2"] == pytest.approx(GEO.i2 * w["ring"] + (1 - GEO.i2) * w["carrier"], abs=1e-12)


def test_rigid_velocities_have_zero_mesh_rates():
    w = gearset.rigid_velocities(GEO, w_ring=70.0, w_carrier=25.0)
    vec = np.zeros(len(INDEX))
    for k, v in w.items():
        vec[INDEX[k]] = v
    for name, g in gearset.mesh_jacobians(GEO):
        assert abs(g @ vec) < 1e-9, name


def test_drive_mode_of_full_model_follows_ratios():
    """Carrier locked: the only rigid mode of the assembled linear model moves S1 and S2
    at i1 and i2 times the ring (MG rotors with their suns, vehicle with the ring)."""
    p = parameters.build(Scenario.from_dict({}))
    phi = linear.rigid_mode(p, carrier_locked=True)
    assert phi[INDEX["carrier"]] == pytest.approx(0.0, abs=1e-9)
    assert phi[INDEX["sun1"]] == pytest.approx(GEO.i1, rel=1e-9)
    assert phi[INDEX["mg1"]] == pytest.approx(GEO.i1, rel=1e-9)
    assert phi[INDEX["sun2"]] == pytest.approx(GEO.i2, rel=1e-9)
    assert phi[INDEX["vehicle"]] == pytest.approx(1.0, rel=1e-9)
