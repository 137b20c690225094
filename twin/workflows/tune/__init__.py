"""Solver tuning: run a scenario over a ladder of solver settings against a fine reference.

    hevtwin tune SCENARIO [--tol-jerk 0.01] [--tol-jerk-trace 0.05] [--tol-tstart S]
                 [--tol-speed 0.01] [--tol-accel X] [--ladder default|quick]
                 [--write-back FILE] [--out DIR] [--serve [--port N]]

A *setting* is (integrator, step h, generalized-alpha rho_inf, ECU sample time,
output sample time). The default ladder varies the integrator and step, and around
three steps the spectral radius, the ECU sample time and the output sample time, one
at a time. Each setting is run (wall time = min over a few repeats, the machine is
noisy) and compared with a *reference* run: RK44 at h = 1e-5 s with the scenario's ECU and
output sample times.

Why RK44 at 1e-5 for the reference: it is explicit, so no Newton solve can settle a stick-slip
switch of the damper's friction washers differently (a tight generalized-alpha solve at 2e-5 did,
for the mean engine: ladder.py), and it is converged well below the tolerances (to 2e-5: j_max
0.005 %, jerk trace 0.4 %) for 1-3 s a run. ECU samples are taken at the first solver step
within half a step of their due time; ``ecu_slips`` still counts any sample that comes a
step late (flagged ``ecu-slip``), as a guard on the clock.

Errors (``trace_error``). The common grid is the reference's output times from the
reference's B1 release to the end of the shorter run; the candidate is linearly
interpolated onto it. Trace errors are max |candidate − reference| divided by the
reference's max |value| on that grid (vehicle acceleration, jerk, engine speed);
the j_max error is |Δj_max| / j_max,ref; the t_start error is absolute, in s.

A setting *qualifies* when it ran, reached the same status as the reference, and
every checked error is within its tolerance; the recommendation is the qualifying
setting with the least wall time (the reference itself is never recommended: it is
not verified against anything finer). A setting that raised SimulationError is
``diverged``; one with non-finite output, or an error > 10× its tolerance that is
still growing at the end of the run, is ``unstable``.

Modules: ladder (settings and ladders), measures (errors against the reference),
recommend (tolerances, rows, recommendation), session (running the ladder),
report (table and plot), writeback (TOML write-back), cli (the subcommand),
server (the live tuning page, --serve; page in static/).
"""
from twin.errors import ScenarioError, SimulationError  # noqa: F401 (tune.ScenarioError as before the split)

from .ladder import (ECU_FACTORS, IMPLICIT_FALLBACK_STEPS, INTEGRATOR_ORDER, LADDERS, OUTPUT_FACTORS, PROBE_STEPS,
                     QUICK_STEPS, REFERENCE_INTEGRATOR, REFERENCE_STEP_S, SPECTRAL_RADII, STEPS, Setting,
                     base_setting, default_ladder, finish_ladder, is_multiple, order_key, quick_ladder,
                     reference_setting, snap_up, validate_setting)
from .measures import (ERROR_DEFINITION, TRACES, TraceError, abs_diff, common_grid, compare, ecu_slips, growing,
                       rel_diff, trace_error)
from .recommend import (CRITERIA, CRITERION_TEXT, UNSTABLE_FACTOR, Recommendation, Row, Tolerances, common_failures,
                        evaluate, margin, recommend)
from .report import format_table, one_line, plot_error_vs_cost
from .session import KEEP_SERIES, TuneReport, measure, run_once, tune
from .writeback import TUNE_COMMENT, update_toml_text, write_back, writeback_values
