"""Energy balance of a full baseline run: input work - dissipation = change of stored energy."""
import pytest

from twin import energy, parameters, simulate as S
from twin.scenario import Scenario


@pytest.fixture(scope="module")
def balance():
    sc = Scenario.from_dict({})
    sc = sc.with_overrides({"output.sample_time_s": sc["solver.step_s"]})   # record every solver step
    raw = S.simulate(sc, full_record=True)
    assert raw.status == "ok"
    return energy.balance(raw.series, parameters.build(sc))


def test_energy_closes(balance):
    """Tolerance: |residual| < 1e-4 of the input work and < 5 % of the dissipated energy
    (generalized-alpha's numerical damping and the trapezoidal quadrature)."""
    assert balance["work_in_J"] > 1e3
    assert balance["dissipated_J"] > 0.5
    assert abs(balance["residual_J"]) < 1e-4 * balance["work_in_J"]
    assert abs(balance["residual_J"]) < 0.05 * balance["dissipated_J"]


def test_dissipation_parts_are_non_negative(balance):
    parts = balance["dissipation_parts_J"]
    assert parts["linear_dampers"] > 0
    assert parts["tds"] > 0
    assert parts["brakes"] > -0.1      # bristle preload released on opening (a few mJ)
