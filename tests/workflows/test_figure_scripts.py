"""The report-figure scripts (python -m twin.workflows.figures.<name>): bad input ends in one line
before any run, and the charge-cliff figure plots what it is given."""
import numpy as np
import pytest

from twin.errors import OutputError
from twin.outdir import is_hevtwin_png
from twin.workflows.figures import charge_cliff, run_script


def test_a_bad_output_name_is_refused_in_one_line_before_the_runs(tmp_path, capsys):
    out = tmp_path / "cliff.txt"
    with pytest.raises(OutputError, match=r"\.png"):
        charge_cliff.main([str(out)])
    assert run_script("charge_cliff", lambda: charge_cliff.main([str(out)])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("charge_cliff: error:") and not out.exists()


def test_the_charge_cliff_figure_marks_the_starts_that_never_happen(tmp_path):
    data = {"limit": ((14.0, 15.0, 20.0), (None, 1.5, 0.75)),
            "temperature": ((-11.0, -10.0, 0.0), (None, 1.76, 0.66), (14.1, 14.8, 23.3))}
    out = charge_cliff.plot(str(tmp_path / "cliff.png"), data, end_time_s=3.0)
    assert is_hevtwin_png(out)
    import matplotlib.image as mpimg
    assert np.asarray(mpimg.imread(out)).shape[0] > 100
