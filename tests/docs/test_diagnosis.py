"""docs/diagnosis.md against the twin: every number of its tables, rerun.

The page's tables (section 1: the study's 24 numbers against the twin; section 2: which event sets
j_max in each case; section 3: the ERT windows) are written by hand from runs. This file reruns
every case (each `[targets.*]` of scenarios/data/calibration.toml, from scenarios/baseline.toml)
and checks each quoted number, so the page fails a test as soon as the code moves it:
j_max to 1 decimal or 1 %, t_start to 3 decimals, the phase names, causes and limits as written.
Self-contained: it reads the page and the calibration file, nothing from other tests.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from twin import api
from twin.metrics import limits_binding_spans

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "diagnosis.md"
BASELINE = ROOT / "scenarios" / "baseline.toml"
CALIBRATION = ROOT / "scenarios" / "data" / "calibration.toml"

#: the page's row label of each calibration target
LABELS = {
    "baseline cold (C, 25 °C)": "cold", "hot (85 °C)": "hot", "compensation on": "compensation",
    "charge limit 15 kW": "charge_15kW", "charge limit 25 kW": "charge_25kW", "point A": "point_A",
    "point E": "point_E", "ERT 0.6": "ert_0_6", "ERT 1.4": "ert_1_4", "S-curve b = 50": "scurve_b_50",
    "battery −10 °C": "battery_minus_10C", "discharge limit 30 kW": "discharge_30kW",
    "MG2 ratio 0.4": "mg2_ratio_0_4", "point B": "point_B", "point D": "point_D", "point F": "point_F",
    "point G": "point_G", "point H": "point_H", "point I": "point_I",
}
STUDY_CASES = [k for k in LABELS if not re.fullmatch(r"point [BDFGHI]", k)]


def _num(cell: str) -> float | None:
    """A number as the page writes it (bold, a Unicode minus, a unit or % after it); None for —."""
    c = cell.replace("**", "").replace("−", "-").strip()
    if c in ("—", ""):
        return None
    return float(re.match(r"[-+]?\d+(\.\d+)?", c).group(0))


def _decimals(cell: str) -> int:
    c = re.match(r"[-+]?\d+(\.(\d+))?", cell.replace("**", "").replace("−", "-").strip())
    return len(c.group(2) or "")


def _table(header_start: str) -> list[list[str]]:
    """The rows (cells) of the page's table whose header line starts with ``header_start``."""
    lines = DOC.read_text(encoding="utf-8").splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(header_start))
    rows = []
    for ln in lines[i + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


def close_j(run: float, quoted: float) -> bool:
    """j_max as quoted: equal at the quoted 1 decimal, or within 1 %."""
    return round(run, 1) == quoted or abs(run - quoted) <= 0.01 * abs(quoted)


def close_t(run: float, quoted: float) -> bool:
    """t_start as quoted: equal at 3 decimals."""
    return abs(run - quoted) <= 0.0005 + 1e-9


@pytest.fixture(scope="module")
def targets():
    return tomllib.loads(CALIBRATION.read_text(encoding="utf-8"))["targets"]


@pytest.fixture(scope="module")
def runs(targets):
    """Every case of the page, run once: (metrics, series, ecu_log)."""
    out = {}
    for name in LABELS.values():
        r = api.run(BASELINE, targets[name].get("overrides", {}))
        out[name] = (r.metrics, r.series, r.ecu_log)
    return out


def test_the_page_is_at_most_400_lines():
    assert len(DOC.read_text(encoding="utf-8").splitlines()) <= 400


def test_section_1_the_study_against_the_twin(targets, runs):
    rows = _table("| case | study j_max")
    assert [r[0] for r in rows] == STUDY_CASES
    within10 = within5 = total = 0
    for label, sj, tj, ej, st, tt, et in rows:
        name = LABELS[label]
        m = runs[name][0]
        for study_cell, twin_cell, err_cell, metric in ((sj, tj, ej, "j_max"), (st, tt, et, "t_start")):
            study, quoted, err = _num(study_cell), _num(twin_cell), _num(err_cell)
            assert study == targets[name].get(metric), (label, metric, "study value")
            close = close_j if metric == "j_max" else close_t
            assert quoted is not None and close(m[metric], quoted), (label, metric, m[metric], quoted)
            if study is None:
                assert err is None, (label, metric)
                continue
            rel = 100.0 * (m[metric] / study - 1.0)          # the error of the run, at the quoted 0.1 %
            slack = 0.051 + 100.0 * abs(m[metric] - quoted) / study
            assert abs(err - rel) <= slack, (label, metric, "error column", rel, err)
            missed = abs(m[metric] / study - 1.0) > 0.10
            assert ("**" in twin_cell) == missed == ("**" in err_cell), (label, metric, "bold marks a miss")
            total += 1
            within10 += not missed
            within5 += abs(m[metric] / study - 1.0) <= 0.05
    assert total == 24
    text = DOC.read_text(encoding="utf-8")
    assert f"meets {within10} of the study's 24 numbers within 10 % and {within5} within 5 %" in text


def test_section_1_the_orderings_over_a_to_i(runs):
    pts = {p: runs["cold" if p == "C" else f"point_{p}"][0] for p in "ABCDEFGHI"}
    j = {p: m["j_max"] for p, m in pts.items()}
    t = {p: m["t_start"] for p, m in pts.items()}
    by_j = sorted(j, key=j.get)
    by_t = sorted(t, key=t.get)
    assert by_j[-1] == "A" and by_j[0] == "E" and by_t[0] == "E"
    text = DOC.read_text(encoding="utf-8")
    assert f"A has the largest jerk ({j['A']:.1f} m/s³; the next is {by_j[-2]} with {j[by_j[-2]]:.1f})" in text
    assert f"E has the smallest jerk ({j['E']:.1f}; {by_j[1]} {j[by_j[1]]:.1f})" in text
    assert f"E has the shortest start ({t['E']:.3f} s; {by_t[1]} {t[by_t[1]]:.3f})" in text


def _peak(m):
    return next(p for p in m["jerk_phases"] if p["phase"] == m["j_max_phase"])


def test_section_2_which_event_sets_j_max(runs):
    rows = _table("| case | j_max [m/s³] | t_start [s] | peak at")
    assert [r[0] for r in rows] == list(LABELS)
    for label, j, t, at, phase, cause, nxt, damper, limits in rows:
        m, s, log = runs[LABELS[label]]
        assert close_j(m["j_max"], _num(j)), (label, m["j_max"], j)
        assert close_t(m["t_start"], _num(t)), (label, m["t_start"], t)
        top = _peak(m)
        assert phase == m["j_max_phase"] == top["phase"], label
        t_at, rpm = re.fullmatch(r"([\d.]+) s, (\d+) rpm", at).groups()
        assert abs(top["t_s"] - float(t_at)) <= 0.0015, (label, top["t_s"], at)
        n_rpm = float(np.interp(top["t_s"], s["t_s"], s["w_engine_rad_s"])) * 30.0 / math.pi
        assert abs(n_rpm - float(rpm)) <= max(2.0, 0.01 * n_rpm), (label, n_rpm, at)
        # the cause: the compression and its angle, the end stop, the order crossings, as the run names them
        event = top["event"]
        k, ang = re.match(r"compression (\d+) \(([−+-]?\d+)°\)", cause).groups()
        k_run, ang_run = re.search(r"compression (\d+) \(([+-]\d+)° from its TDC\)", event).groups()
        assert k == k_run and abs(int(ang.replace("−", "-")) - int(ang_run)) <= 2, (label, cause, event)
        for where in ("in", "at"):
            assert (f"damper {where} its end stop" in cause) == (f"damper {where} its end stop" in event), (label, event)
        orders_doc = set(re.findall(r"order (\d) on the ([\d.]+) Hz mode", cause))
        orders_run = set(re.findall(r"order (\d) at \d+ rpm \([\d.]+ Hz\) on the ([\d.]+) Hz", event))
        assert orders_doc == orders_run, (label, cause, event)
        # the next-largest phase and its share of j_max
        name, val, share = re.fullmatch(r"(.+) ([\d.]+) \(([\d.]+)\)", nxt).groups()
        rest = max((p for p in m["jerk_phases"] if p is not top), key=lambda p: p["j_max"])
        assert name == rest["phase"], (label, nxt, rest["phase"])
        assert close_j(rest["j_max"], float(val)), (label, rest["j_max"], nxt)
        assert abs(rest["j_max"] / m["j_max"] - float(share)) <= 0.006, (label, nxt)
        # the damper's peak and its margin to the stop
        peak, margin = (_num(c) for c in damper.split("/"))
        assert abs(m["tds_twist_peak_deg"] - peak) <= 0.06 and abs(m["tds_stop_margin_deg"] - margin) <= 0.06, label
        # the limits that cut: names, samples, first and last sample time
        spans = limits_binding_spans(log["t"], log["limits_mask"])
        assert {n: v[0] for n, v in spans.items()} == m["limits_binding_samples"]
        quoted = {n: (int(c), float(a), float(b)) for n, c, a, b in
                  re.findall(r"(\w+) (\d+) \(([\d.]+)–([\d.]+) s\)", limits)}
        assert set(quoted) == set(spans), (label, limits, spans)
        for n, (c, a, b) in quoted.items():
            cr, ar, br = spans[n]
            assert abs(cr - c) <= max(2, 0.01 * c), (label, n, cr, c)
            assert abs(ar - a) <= 0.0051 and abs(br - b) <= 0.0051, (label, n, ar, br, a, b)


def test_section_3_the_ert_windows(runs):
    rows = _table("| window | ERT 0 |")
    header = next(ln for ln in DOC.read_text(encoding="utf-8").splitlines() if ln.startswith("| window | ERT 0 |"))
    ratios = [float(c.replace("ERT", "").strip()) for c in header.strip().strip("|").split("|")[1:]]
    assert ratios == [0.0, 0.6, 1.0, 1.4]
    series = {}
    for e in ratios:
        case = {0.6: "ert_0_6", 1.0: "cold", 1.4: "ert_1_4"}.get(e)
        series[e] = runs[case][1] if case else api.run(BASELINE, {"engine.ert_ratio": e}).series
    for row in rows:
        a, b = (float(x) for x in re.match(r"([\d.]+)–([\d.]+) s", row[0]).groups())
        for e, cell in zip(ratios, row[1:]):
            t = series[e]["t_s"]
            w = (t >= a) & (t < b)
            peak = float(np.max(np.abs(series[e]["jerk_m_s3"][w])))
            assert close_j(peak, _num(cell)), (row[0], e, peak, cell)
