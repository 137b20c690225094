"""Figure: the FMU simulated by fmpy against `hevtwin run` of the same scenario.

    python -m twin.workflows.figures.fmu_vs_run [OUT.png] [--set key=value]...

Builds the FMU of scenarios/baseline.toml (mean engine, 1.2 s by default), simulates it with
fmpy (start request at the scenario's release time, communication step output.sample_time_s)
and plots engine, MG1 and ring speeds and the vehicle acceleration of both, with the
largest deviation of each trace in % of its range (the run shifted by the one ECU sample the
FMU's start request waits for). Needs pythonfmu and fmpy.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from twin import api
from twin.outdir import check_output_file, is_hevtwin_png, save_figure_file
from twin.scenario import parse_override

TRACES = (("w_engine", "w_engine_rad_s", "engine [rad/s]"), ("w_mg1", "w_mg1_rad_s", "MG1 [rad/s]"),
          ("w_ring", "w_ring_rad_s", "ring [rad/s]"), ("a_vehicle", "a_vehicle_m_s2", "vehicle accel. [m/s²]"))


def compare(overrides: dict | None = None):
    """(fmpy result, api.run result) of the baseline with ``overrides``."""
    import fmpy

    from twin.workflows.fmu.build import build_fmu
    ov = {"engine.model": "mean", "simulation.end_time_s": 1.2, **(overrides or {})}
    sc = api.load_scenario(Path(__file__).resolve().parents[3] / "scenarios" / "baseline.toml", ov)
    ref = api.run(sc)
    t_end, t_req = sc["simulation.end_time_s"], sc["control.release_time_s"]
    with tempfile.TemporaryDirectory() as tmp:
        fmu = build_fmu(sc, Path(tmp) / "hevtwin.fmu")
        inp = np.array([(0.0, False), (t_req, True)], dtype=[("time", float), ("engine_start_request", np.bool_)])
        r = fmpy.simulate_fmu(str(fmu), stop_time=t_end, output_interval=sc["output.sample_time_s"], input=inp)
    return r, ref


def plot(out: str | Path, overrides: dict | None = None) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    r, ref = compare(overrides)
    s = ref.series
    # a request at communication point t acts at the ECU sample at t, which the FMU shows at the
    # first communication point after it: the release's shift on the ECU grid is taken out (0 when
    # the request comes at the run's release time, as here; tests/workflows/test_fmu.py)
    ts = float(ref.scenario["control.sample_time_s"])
    shift = ts * np.floor((float(r["time"][np.argmax(r["stage"] >= 2)]) - ref.metrics["t_release"]) / ts + 1e-6)
    t_run = s["t_s"] + shift
    fig, axes = plt.subplots(len(TRACES), 1, figsize=(9, 9), sharex=True)
    dev = {}
    for ax, (fmu_name, run_name, label) in zip(axes, TRACES):
        y_run = np.interp(r["time"], t_run, s[run_name])
        dev[fmu_name] = float(np.max(np.abs(r[fmu_name] - y_run)) / np.ptp(s[run_name]) * 100)
        ax.plot(t_run, s[run_name], lw=2.5, alpha=0.5, label=f"hevtwin run (shifted {1e3 * shift:.1f} ms)")
        ax.plot(r["time"], r[fmu_name], "--", lw=1, label=f"FMU in fmpy (max dev. {dev[fmu_name]:.2g} % of range)")
        ax.set_ylabel(label)
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("FMU (fmpy, step-wise) vs hevtwin run: baseline, mean engine")
    fig.tight_layout()
    save_figure_file(fig, out, dpi=80)
    plt.close(fig)
    return dev


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    ov = {}
    while "--set" in args:
        i = args.index("--set")
        k, v = parse_override(args[i + 1])
        ov[k] = v
        del args[i:i + 2]
    out = args[0] if args else "docs/figures/fmu_vs_run.png"
    check_output_file(out, ".png", "OUT.png", ours=is_hevtwin_png)        # before the build and the runs
    dev = plot(out, ov)
    print(f"{out}: " + ", ".join(f"{k} {v:.3g} %" for k, v in dev.items()))
    return 0


if __name__ == "__main__":
    from twin.workflows.figures import run_script
    raise SystemExit(run_script("fmu_vs_run", main))
