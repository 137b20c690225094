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
