"""The structure table with trial settings (twin.workflows.calibrate.structure)."""
from twin.workflows.calibrate import structure


def test_a_setting_applied_to_every_run_makes_its_own_case_the_baseline(capsys):
    """With the 30 kW discharge limit set for every run, the discharge case is the baseline run
    itself: +0 % on both metrics, while the study's change stays in its column."""
    assert structure.main(["--set", "battery.discharge_limit_kW=30", "--workers", "2"]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert "| discharge_30kW | +27 % | +0 % | -6 % | +0 % |" in rows
    assert sum(r.startswith("| ") for r in rows) == 1 + 12        # the header and twelve cases


def test_a_bad_setting_is_one_clear_error_before_any_run(capsys):
    assert structure.main(["--set", "engine.ert_ratoi=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key 'engine.ert_ratoi'" in err


def test_against_baseline_shows_each_cases_change_study_beside_twin():
    """A level error common to all runs cancels; an inert case shows +0 % where the study moved;
    a target without a metric, or a run that did not start, shows a dash."""
    targets = {"cold": {"j_max": 100.0, "t_start": 0.5}, "limit": {"j_max": 130.0, "t_start": 0.45},
               "slow": {"t_start": 1.0}, "stall": {"j_max": 150.0, "t_start": 1.0}, "ordering_only": {"overrides": {}}}
    got = {"cold": {"j_max": 80.0, "t_start": 0.6}, "limit": {"j_max": 80.0, "t_start": 0.54},
           "slow": {"j_max": 3.0, "t_start": None}, "ordering_only": {"j_max": 90.0, "t_start": 0.6},
           "stall": {"j_max": 3.0, "t_start": None, "status": "not_started"}}
    rows = structure.against_baseline(targets, got).splitlines()
    assert "| limit | +30 % | +0 % | -10 % | -10 % |" in rows
    assert "| slow | — | — | +100 % | — |" in rows
    assert "| stall | +50 % | no start | +100 % | no start |" in rows
    assert not any(r.startswith(("| cold ", "| ordering_only ")) for r in rows)
