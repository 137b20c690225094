"""What binds in a start, from the twin's own signals: a table for docs/diagnosis.md.

    python -m twin.workflows.figures.case_signals [--set key=value]... [--case NAME key=value ...]

Without ``--case`` it runs the baseline and the six released cases of docs/diagnosis.md
("Sixth pass"). For each start it prints j_max (and when, at which crank speed), t_start, the
limits that cut a motor command during the crank (ECU samples, first and last time; every limit
that cut counts, so MG2's envelope shows beside MG1's), the largest MG1 and MG2 torques and electrical powers during
the cranking against their limits, the battery's limits and lowest bus voltage, the damper's peak
twist and its margin to the end stop, and the crank speed reached against the ignition speed.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from twin import api
from twin.metrics import limits_binding_spans
from twin.scenario import parse_override

RPM = 60.0 / (2.0 * math.pi)
BASELINE = Path(__file__).resolve().parents[3] / "scenarios" / "baseline.toml"
CASES = [("baseline", {}), ("ERT ratio 0.6", {"engine.ert_ratio": 0.6}), ("ERT ratio 1.4", {"engine.ert_ratio": 1.4}),
         ("S-curve b = 50", {"control.scurve_b": 50.0}), ("battery -10 °C", {"battery.temperature_C": -10.0}),
         ("discharge limit 30 kW", {"battery.discharge_limit_kW": 30.0}),
         ("MG2 torque ratio 0.4", {"motors.mg2_torque_ratio": 0.4})]


def signals(overrides: dict) -> dict:
    r = api.run(BASELINE, overrides)
    m, s, log = r.metrics, r.series, r.ecu_log
    t = s["t_s"]
    t0 = m["t0"] if m["t0"] is not None else t[0]
    tf = m["tf"] if m["tf"] is not None else t[-1]
    crank = (t >= t0) & (t <= tf)
    lo, hi = m["jerk_window_s"]
    w = (t >= lo) & (t <= hi)
    k = np.flatnonzero(w)[np.argmax(np.abs(s["jerk_m_s3"][w]))]
    lt = log["t"]
    lc = (lt >= t0) & (lt <= tf)
    return {"j_max": m["j_max"], "t_jmax": t[k], "w_jmax_rpm": s["w_engine_rad_s"][k] * RPM, "t_start": m["t_start"],
            "limits": limits_binding_spans(lt[lc], log["limits_mask"][lc]), "samples": int(lc.sum()),
            "T_mg1_max": float(np.max(np.abs(s["T_mg1_Nm"][crank]))), "T_mg2_max": float(np.max(s["T_mg2_Nm"][crank])),
            "P_mg1_min_kW": float(np.min(log["P_mg1_W"][lc])) / 1e3, "P_mg2_max_kW": float(np.max(log["P_mg2_W"][lc])) / 1e3,
            "P_bus_max_kW": float(np.max(log["P_bus_W"][lc])) / 1e3,
            "charge_limit_kW": -float(log["P_charge_limit_W"][lc][0]) / 1e3,
            "discharge_limit_kW": float(log["P_discharge_limit_W"][lc][0]) / 1e3,
            "u_dc_min_V": float(np.min(log["u_dc_V"][lc])), "twist_deg": m["tds_twist_peak_deg"],
            "stop_margin_deg": m["tds_stop_margin_deg"], "w_max_rpm": float(np.max(s["w_engine_rad_s"][crank])) * RPM,
            "ignition_rpm": m["models"]["ignition_speed_rpm"]}


def table(cases) -> str:
    head = ("| case | j_max [m/s³] (at t, crank rpm) | t_start [s] | limits that cut a command: ECU samples of the crank (first–last) "
            "| MG1 max / MG2 max [N·m] | P_MG1 min / P_MG2 max / P_bus max [kW] | charge / discharge limit [kW], "
            "u_dc min [V] | damper peak (margin) [°] | crank max / ignition [rpm] |")
    rows = [head, "|" + "---|" * 9]
    for name, ov in cases:
        g = signals(ov)
        lim = ", ".join(f"{k} {n} ({a:.2f}–{b:.2f} s)" for k, (n, a, b) in g["limits"].items()) or "none"
        ts = "never" if g["t_start"] is None else f"{g['t_start']:.3f}"
        rows.append(f"| {name} | {g['j_max']:.1f} ({g['t_jmax']:.3f} s, {g['w_jmax_rpm']:.0f}) | {ts} | {lim} "
                    f"(of {g['samples']}) | {g['T_mg1_max']:.1f} / {g['T_mg2_max']:.1f} | {g['P_mg1_min_kW']:.1f} / "
                    f"{g['P_mg2_max_kW']:.1f} / {g['P_bus_max_kW']:.1f} | {g['charge_limit_kW']:.1f} / "
                    f"{g['discharge_limit_kW']:.1f}, {g['u_dc_min_V']:.0f} | {g['twist_deg']:.1f} "
                    f"({g['stop_margin_deg']:.1f}) | {g['w_max_rpm']:.0f} / {g['ignition_rpm']:.0f} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    common = {}
    cases = []
    while args:
        a = args.pop(0)
        if a == "--set":
            common.update([parse_override(args.pop(0))])
        elif a == "--case":
            name, ov = args.pop(0), {}
            while args and not args[0].startswith("--"):
                ov.update([parse_override(args.pop(0))])
            cases.append((name, ov))
        else:
            print(f"case_signals: unknown argument {a!r}", file=sys.stderr)
            return 2
    cases = cases or CASES
    print(table([(n, {**common, **ov}) for n, ov in cases]))
    return 0


if __name__ == "__main__":
    from twin.workflows.figures import run_script
    raise SystemExit(run_script("case_signals", main))
