"""How the start time depends on MG1's charge allowance: t_start against a fixed charge limit, and
against the battery temperature through the map's plating-limited charge current, in one figure
for docs/diagnosis.md (§2, the charge-limited cranks).

    python -m twin.workflows.figures.charge_cliff [OUT.png]

Each point is one crank-angle run of scenarios/baseline.toml with one override; a run that does
not reach the ignition speed in the scenario's end time is drawn as a cross at the top edge.
"""
from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from twin import api

BASELINE = Path(__file__).resolve().parents[3] / "scenarios" / "baseline.toml"
LIMITS_KW = (13.5, 14.0, 14.25, 14.5, 14.75, 15.0, 15.5, 16.0, 17.0, 18.5, 20.0, 22.5, 25.0)
TEMPS_C = (-14.0, -12.0, -11.0, -10.0, -9.0, -8.0, -6.0, -4.0, -2.0, 0.0, 5.0, 10.0)


def _start(job):
    key, value = job
    r = api.run(BASELINE, {key: value})
    m = r.metrics
    return m["t_start"], -float(r.ecu_log["P_charge_limit_W"][0]) / 1e3


def sweep(workers: int = 2) -> dict:
    """{"limit": (kW, t_start), "temperature": (°C, t_start, the map's charge limit kW)}."""
    jobs = [("battery.charge_limit_kW", v) for v in LIMITS_KW] + [("battery.temperature_C", v) for v in TEMPS_C]
    with ProcessPoolExecutor(workers) as ex:
        res = list(ex.map(_start, jobs))
    n = len(LIMITS_KW)
    return {"limit": (LIMITS_KW, [r[0] for r in res[:n]]),
            "temperature": (TEMPS_C, [r[0] for r in res[n:]], [r[1] for r in res[n:]])}


def plot(path_png: str, data: dict, end_time_s: float) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from twin.outdir import save_figure_file

    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.8))
    for ax, (xs, ts), xlabel in ((axes[0], data["limit"], "charge limit [kW] (battery.charge_limit_kW)"),
                                 (axes[1], data["temperature"][:2], "battery temperature [°C] (map limits)")):
        t = np.array([np.nan if v is None else v for v in ts], float)
        x = np.asarray(xs, float)
        ok = np.isfinite(t)
        ax.plot(x[ok], t[ok], "o-", color="C0", label="starts")
        if (~ok).any():
            ax.plot(x[~ok], np.full((~ok).sum(), end_time_s), "x", color="C3", ms=9,
                    label=f"no start in {end_time_s:g} s")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("t_start [s]")
        ax.set_ylim(0.0, end_time_s * 1.05)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].axhline(1.515, color="0.5", ls=":", lw=1)
    axes[0].annotate("study, 15 kW: 1.515 s", (15.0, 1.515), xytext=(17.5, 1.9), fontsize=8,
                     arrowprops={"arrowstyle": "->", "color": "0.5"})
    axes[1].axhline(1.763, color="0.5", ls=":", lw=1)
    axes[1].annotate("study, −10 °C: 1.763 s", (-10.0, 1.763), xytext=(-6.0, 2.1), fontsize=8,
                     arrowprops={"arrowstyle": "->", "color": "0.5"})
    sec = axes[1].twinx()
    sec.plot(data["temperature"][0], data["temperature"][2], "s--", color="C2", ms=4, lw=1)
    sec.set_ylabel("map charge limit [kW]", color="C2")
    sec.tick_params(axis="y", colors="C2")
    fig.suptitle("MG1's charge allowance against the start time (baseline, point C)")
    fig.tight_layout()
    save_figure_file(fig, path_png, dpi=110)
    plt.close(fig)
    return path_png


def main(argv: list[str]) -> int:
    from twin.outdir import check_output_file, is_hevtwin_png
    out = argv[0] if argv else "charge_cliff.png"
    check_output_file(out, ".png", "OUT.png", ours=is_hevtwin_png)        # before the runs
    end = float(api.load_scenario(BASELINE)["simulation.end_time_s"])
    data = sweep()
    for (x, t) in zip(*data["limit"]):
        print(f"charge limit {x:6.2f} kW: t_start {t}")
    for (x, t, c) in zip(*data["temperature"]):
        print(f"battery {x:6.1f} °C (charge limit {c:5.2f} kW): t_start {t}")
    print(plot(out, data, end))
    return 0


if __name__ == "__main__":
    from twin.workflows.figures import run_script
    sys.exit(run_script("charge_cliff", lambda: main(sys.argv[1:])))
