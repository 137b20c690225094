"""Mean-value engine: the fast polynomial equals the documented friction + pumping laws."""
import numpy as np
import pytest

from bodies import datafile, engine_friction as ef
from bodies.engine_mean import MeanEngine

ENG = datafile.load("engine")


@pytest.mark.parametrize("coolant,manifold", [(25.0, 101.0), (85.0, 60.0), (-10.0, 80.0)])
def test_polynomial_matches_the_laws(coolant, manifold):
    e = MeanEngine(ENG, coolant_temp_C=coolant, manifold_pressure_kPa=manifold)
    w = np.array([0.5, 10.0, 100.0, 250.0, 400.0])
    law = (ef.friction_torque_Nm(w, coolant, ENG) + ef.pumping_torque_Nm(w, manifold, ENG)) \
        * ef.smooth_sign(w, ENG["friction"]["zero_speed_band_rad_s"])
    np.testing.assert_allclose(-e.mean_motoring_torque_Nm(w), law, rtol=1e-12)
    np.testing.assert_allclose([e._motoring(x) for x in w], e.mean_motoring_torque_Nm(w), rtol=1e-12)
    # the ECU's scalar path is the vectorised one bit for bit
    ws = np.concatenate([w, -w, [0.0, 1e-9, 3000.0]])
    assert all(e.mean_motoring_torque_Nm(float(x)) == v for x, v in zip(ws, e.mean_motoring_torque_Nm(ws)))


def test_colder_engine_resists_more():
    cold = MeanEngine(ENG, coolant_temp_C=25.0, manifold_pressure_kPa=101.0)
    hot = MeanEngine(ENG, coolant_temp_C=85.0, manifold_pressure_kPa=101.0)
    assert cold.mean_motoring_torque_Nm(100.0) < hot.mean_motoring_torque_Nm(100.0) < 0
