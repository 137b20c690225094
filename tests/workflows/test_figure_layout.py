"""Every figure the README's examples write, checked for legibility with twin/figure_check.py: no
text box (title, label, tick label, annotation, legend) overlaps another or leaves the figure, no
data point lies outside its axes, no legend covers data. A run's start.png and electrical.png for
the baseline, point A, a start that does not happen and a title with eight overrides; the study,
sensitivity, optimize (Pareto), tune and modes (Campbell) figures on small synthetic tables or
one of those runs. Plus what each figure must say: the engine's torque on its own axis, the
damper's end stop, one evaluation window, "no start" never joined to a line nor drawn at its
censored value, one colour per variant."""
from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from twin import api, figure_check, outdir  # noqa: E402
from twin.plotting import crank_crossings, plot_electrical, plot_start, variant_colours  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "scenarios" / "baseline.toml"
EIGHT = {"engine.ivc_deg": 150, "engine.initial_crank_angle_deg": 160, "control.scurve_a": 100.0,
         "control.scurve_b": 200.0, "control.scurve_c": 0.05, "control.compensation": True,
         "control.torque_rate_limit_Nm_s": 2000.0, "battery.soc_pct": 60.0}
CASES = {"baseline": {}, "point A": {"operating_point.name": "A"},
         "no start": {"battery.charge_limit_kW": 5.0},           # the crank never turns: status not_started
         "eight overrides": EIGHT}


@pytest.fixture(scope="module")
def runs():
    return {name: api.run(api.load_scenario(BASE, ov)) for name, ov in CASES.items()}


@pytest.fixture
def folder(tmp_path):
    return outdir.claim(tmp_path / "figures")


def _check(fig) -> None:
    found = figure_check.problems(fig)
    plt.close(fig)
    assert found == []


def _saved(found) -> list:
    """The figures saved inside figure_check.checked(), each with no problem."""
    assert found, "no figure was saved"
    assert [(name, p) for name, p, _ in found if p] == []
    return [fig for _, _, fig in found]


def _axes(fig, ylabel: str):
    return next(a for a in fig.axes if a.get_ylabel().startswith(ylabel))


def _texts(fig) -> list[str]:
    return [t.get_text() for t in fig.texts] + [t.get_text() for a in fig.axes for t in a.texts] + [
        t.get_text() for a in fig.axes if a.get_legend() for t in a.get_legend().get_texts()] + [
        t.get_text() for leg in fig.legends for t in leg.get_texts()]


# --- the checks themselves -----------------------------------------------------------------

def test_the_checks_find_what_they_are_for():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1, 2], [0, 1, 2], "o-", label="data")
    ax.set_xlim(0, 2)                      # the markers at both ends sit on the frame: half clipped
    ax.set_ylim(0, 2)
    ax.text(0.5, 1.5, "a label")
    ax.text(0.55, 1.52, "another label")   # on top of the first
    ax.text(1.9, 1.0, "far too long a label for this corner")   # out of the figure
    ax.legend(loc="center")                # over the line
    r = figure_check.renderer(fig)
    assert any("'a label'" in p and "another label" in p for p in figure_check.text_overlaps(fig, r))
    assert any("far too long" in p for p in figure_check.texts_outside(fig, r))
    assert any("'data' outside" in p for p in figure_check.points_outside(fig, r=r))
    assert any("covers 'data'" in p for p in figure_check.legends_over_data(fig, r))
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1, 2], [0, 1, 2], "o-", label="data")
    ax.legend(loc="upper left")
    assert figure_check.problems(fig) == []
    plt.close(fig)


def test_spread_keeps_order_bounds_and_gaps():
    centres, sizes = [15.0, 15.5, 16.0, 30.0, 99.0], [4.0, 4.0, 4.0, 2.0, 6.0]
    pos = figure_check.spread(centres, sizes, 0.0, 100.0, gap=1.0)
    order = np.argsort(pos)
    assert list(order) == [0, 1, 2, 3, 4]
    for i, j in zip(order, order[1:]):
        assert pos[j] - sizes[j] / 2 >= pos[i] + sizes[i] / 2 + 1.0 - 1e-9
    assert min(p - s / 2 for p, s in zip(pos, sizes)) >= 0.0 and max(p + s / 2 for p, s in zip(pos, sizes)) <= 100.0
    assert pos[3] == 30.0                                   # who is not crowded stays put
    assert abs(np.mean(pos[:3]) - 15.5) < 1e-9              # a crowd spreads about its mean


# --- a run's figures ------------------------------------------------------------------------

@pytest.mark.parametrize("case", list(CASES))
def test_start_figure_is_legible_and_answers_why_and_when(runs, case):
    res = runs[case]
    fig = plot_start(res)
    engine = _axes(fig, "engine torque")
    assert [ln.get_label() for ln in engine.lines if not ln.get_label().startswith("_")] == ["engine"]
    motors = _axes(fig, "torque")
    assert {ln.get_label() for ln in motors.lines} >= {"MG1", "MG2", "B1 brake"}
    crank = _axes(fig, "crank speed")
    w = res.series["w_engine_rad_s"] * 60 / (2 * math.pi)
    assert crank.get_ylim()[1] < 1.5 * max(w.max(), 1000.0)        # the crank's own scale, not the motors'
    twist = _axes(fig, "damper twist")
    stop = res.scenario.component("driveline")["tds"]["stop_angle_deg"]
    levels = {round(ln.get_ydata()[0], 6) for ln in twist.lines if ln.get_label().startswith("end stop")}
    assert levels == {round(stop, 6)}
    strip = fig.axes[0]
    names = [t for t in strip.texts]
    assert len({round(t.get_position()[1], 6) for t in names}) == 1       # one fixed row
    assert {"EV", "B1 release"} <= {t.get_text() for t in names}
    jerk = _axes(fig, "jerk")
    spans = [p for a in fig.axes for p in a.patches if p.get_label() and not p.get_label().startswith("_")]
    assert [p.get_label() for p in spans] == ["evaluation window\n(j_max, comfort)"]
    assert any("red line in every panel" in t.get_text() for t in jerk.get_legend().get_texts())
    text = " ".join(_texts(fig))
    if res.metrics["status"] == "not_started":
        assert "no start" in text and "t_start =" not in text
    else:
        assert f"t_start {res.metrics['t_start']:.3f} s" in text
    for k, v in res.scenario.overrides.items():
        assert k in text
    _check(fig)


def test_start_figure_marks_each_jerk_phase_when_the_metrics_carry_them(runs):
    res = runs["baseline"]
    bare = SimpleNamespace(**{**vars(res), "metrics": {k: v for k, v in res.metrics.items() if k != "jerk_phases"}})
    assert "phase" not in " ".join(_texts(plot_start(bare)))
    real = [t.get_text() for t in _axes(plot_start(res), "jerk").texts]        # the run's own phases
    assert real == [f"{p['phase']} {p['j_max']:.0f}" for p in res.metrics["jerk_phases"]]
    t_j = float(res.series["t_s"][np.argmax(np.abs(res.series["jerk_m_s3"]))])
    phases = [{"phase": "release", "from_s": 0.10, "to_s": 0.17, "j_max": 4.1, "t_s": 0.12, "event": "B1"},
              {"phase": "cranking", "from_s": 0.17, "to_s": 0.79, "j_max": res.metrics["j_max"], "t_s": t_j,
               "event": "compression"},
              {"phase": "ECVT", "from_s": 0.79, "to_s": 1.09, "j_max": 55.0, "t_s": 0.68, "event": "firing"},
              {"phase": "broken"}]                                       # a malformed entry is left out
    marked = SimpleNamespace(**{**vars(res), "metrics": {**res.metrics, "jerk_phases": phases}})
    fig = plot_start(marked)
    jerk = _axes(fig, "jerk")
    labels = [t.get_text() for t in jerk.texts]
    assert labels == ["release 4", f"cranking {res.metrics['j_max']:.0f}", "ECVT 55"]
    _check(fig)


@pytest.mark.parametrize("case", list(CASES))
def test_electrical_figure_is_legible(runs, case):
    res = runs[case]
    fig = plot_electrical(res)
    colours = {}
    for a in fig.axes:
        for ln in a.lines:
            if not ln.get_label().startswith("_"):
                colours.setdefault(matplotlib.colors.to_hex(ln.get_color()), set()).add(ln.get_label())
    stages = {"EV", "B1 release", "cranking", "ECVT"}
    for col, labels in colours.items():                 # a stage's colour means that stage only
        assert not (labels & stages) or len(labels) == 1, (col, labels)
    _check(fig)


def test_the_start_figure_marks_the_crossings_hevtwin_modes_finds():
    from twin.workflows.modes import modes as M
    from twin import parameters
    sc = api.load_scenario(BASE)
    p = parameters.build(sc)
    expected = sorted(n for name, kw in M.CRANKING for _, _, n in M.crossings([m.f_Hz for m in M.modes(p, **kw)], 1000))
    assert [n for _, _, n in crank_crossings(sc, 1000)] == pytest.approx(expected, rel=1e-9)


# --- study ------------------------------------------------------------------------------------

def _row(value, point="", j=None, t=None, status="ok") -> dict:
    return {"value": json.dumps(value), "point": point, "status": status, "error": "",
            "j_max": "" if j is None else repr(j), "t_start": "" if t is None else repr(t)}


def test_study_figures_are_legible_and_show_no_start_apart(folder):
    from twin.workflows.study.figures import NO_START, draw_figures, sweep_figure, variant_figure
    ratio = [_row(0.5, j=207.0, status="not_started"), _row(0.7, j=164.0, t=1.05), _row(0.85, j=112.0, t=0.75),
             _row(1.0, j=108.0, t=0.618), _row(1.2, j=89.0, t=0.51), _row(1.4, j=69.0, t=0.46)]
    rate = [_row(500, j=115.0, t=0.67), _row(1000, j=108.5, t=0.64), _row(2000, j=108.0, t=0.62),
            _row(10000, j=108.0, t=0.618), _row("none", j=108.0, t=0.618)]
    crossed = [_row(v, p, j=(300.0 if p == "A" else 110.0) - v, t=0.6 + (1.4 if p == "A" else 0.0))
               for p in "ABC" for v in (10, 20, 30)] + [_row(5, "A", j=20.0, status="not_started")]
    onoff = [_row(False, j=108.0, t=0.618), _row(True, j=63.8, t=0.644)]
    onoff_pts = [_row(v, p, j=100.0 + 10 * i, t=0.6, status="not_started" if (p, v) == ("A", True) else "ok")
                 for i, p in enumerate("AB") for v in (False, True)]
    points = [_row(p, j=100.0 + (200 if p == "A" else 0), t=0.6) for p in "ABCDEFGHI"]
    conds = {p: (19.0 + 7 * i, 400.0 / (i + 1)) for i, p in enumerate("ABCDEFGHI")}
    variants = [_row(v, p, j=j, t=0.6, status="not_started" if (v, p) == ("synthesis", "A") else "ok")
                for p in "ABC" for v, j in (("BC", 296.0), ("compensation", 60.0), ("synthesis", 37.0))]
    variants2 = [_row(v, p, j=50.0, t=0.6) for p in "ABC" for v in ("BC", "BC + ring priority", "synthesis")]
    jobs = [(sweep_figure, ("MG1 max-torque ratio: motors.mg1_torque_ratio", "motors.mg1_torque_ratio", ratio, 1.0,
                            folder / "ratio.png")),
            (sweep_figure, ("Rate limit", "control.torque_rate_limit_Nm_s", rate, "none", folder / "rate.png")),
            (sweep_figure, ("Crossed", "engine.ivc_deg", crossed, 20, folder / "crossed.png", conds)),
            (sweep_figure, ("Compensation", "control.compensation", onoff, False, folder / "onoff.png")),
            (sweep_figure, ("Compensation by point", "control.compensation", onoff_pts, False, folder / "onoff2.png",
                            conds)),
            (sweep_figure, ("Points", "operating_point.name", points, "C", folder / "points.png", conds)),
            (variant_figure, ("Variants", variants, folder / "variants.png", conds)),
            (variant_figure, ("Ring priority", variants2, folder / "variants2.png", conds))]
    with figure_check.checked() as found:
        draw_figures(jobs, workers=1)
    figs = _saved(found)
    ratio_fig = figs[0]
    for a in ratio_fig.axes:
        joined = [ln for ln in a.lines if ln.get_marker() == "o"]
        assert joined and all(0.5 not in ln.get_xdata() for ln in joined)   # the no-start run is no part of the line
        edge = [ln for ln in a.lines if ln.get_label() == NO_START or ln.get_marker() == "v"]
        assert edge and all(list(ln.get_ydata()) == [0.95] for ln in edge)  # at the top edge, not at 207
    assert "no start" in _texts(ratio_fig)
    onoff_fig = figs[3]
    assert [t.get_text() for t in onoff_fig.axes[0].get_xticklabels()] == ["off (base)", "on"]
    assert not [ln for ln in onoff_fig.axes[0].lines if ln.get_label() == "base"]    # no line through the bars
    for fig in figs[:6]:                                  # headroom: the largest value below the top
        for a in fig.axes:
            ys = [y for ln in a.lines if ln.get_marker() == "o" for y in ln.get_ydata()]
            ys += [p.get_height() for p in a.patches if hasattr(p, "get_height")]
            if ys:
                assert max(ys) < 0.92 * a.get_ylim()[1]
    # one colour per variant across the report: BC and synthesis the same in both variant figures
    def bar_colours(fig):
        return {c.get_label(): matplotlib.colors.to_hex(c.patches[0].get_facecolor())
                for c in fig.axes[0].containers if c.patches}
    one, two = bar_colours(figs[6]), bar_colours(figs[7])
    assert one["BC"] == two["BC"] and one["synthesis"] == two["synthesis"]
    assert len(set(one.values()) | set(two.values())) == 4                # four variants, four colours


def _band(j, t, not_started=0, n=16, w=0.1) -> dict:
    """A row's draw bands as cells.draw_bands gives them (±w around j and t)."""
    b = {"draws": n, "started": n - not_started, "not_started": not_started, "failed": 0,
         "not_started_draws": list(range(not_started)), "failed_draws": []}
    b["j_max"] = {"median": j, "q05": j * (1 - w), "q95": j * (1 + w), "n": n}
    b["t_start"] = None if t is None or not_started == n else {"median": t, "q05": t * (1 - w), "q95": t * (1 + 1.5 * w),
                                                               "n": n - not_started}
    return b


def test_banded_study_figures_are_legible_and_name_the_draws_that_did_not_start(folder):
    """hevtwin study --posterior: the draws' band shaded behind each line, error bars on bars, the
    validity map's predictive band and released numbers; a value where draws did not start named."""
    from twin.workflows.study.figures import (BAND, DRAWS_NO_START, NO_START, PREDICTIVE, RELEASED, draw_figures,
                                              sweep_figure, variant_figure)
    ratio = [_row(0.5, j=207.0, status="not_started"), _row(0.7, j=164.0, t=1.05), _row(0.85, j=112.0, t=0.75),
             _row(1.0, j=108.0, t=0.618), _row(1.2, j=89.0, t=0.51), _row(1.4, j=69.0, t=0.46)]
    key = lambda r: (r["value"], r["point"])                                       # noqa: E731
    bands = {key(r): _band(float(r["j_max"]), float(r["t_start"] or 1.3), 16 if i == 0 else 3 if i == 1 else 0)
             for i, r in enumerate(ratio)}
    pred = {k: {"j_max": _band(b["j_max"]["median"], None, w=0.25)["j_max"],
                "t_start": b["t_start"] and _band(0, b["t_start"]["median"], w=0.25)["t_start"]} for k, b in bands.items()}
    released = {(json.dumps(0.7), ""): {"j_max": 190.0, "t_start": 1.0}, (json.dumps(1.0), ""): {"j_max": 109.4}}
    onoff = [_row(False, j=108.0, t=0.618), _row(True, j=63.8, t=0.644)]
    onoff_b = {key(r): _band(float(r["j_max"]), float(r["t_start"]), 2 * i) for i, r in enumerate(onoff)}
    rate = [_row(500, j=115.0, t=0.67), _row(2000, j=108.0, t=0.62), _row(10000, j=108.0, t=0.618),
            _row("none", j=108.0, t=0.618)]
    rate_b = {key(r): _band(float(r["j_max"]), float(r["t_start"])) for r in rate}
    conds = {p: (19.0 + 7 * i, 400.0 / (i + 1)) for i, p in enumerate("ABCDEFGHI")}
    points = [_row(p, j=100.0 + (200 if p == "A" else 0), t=0.6) for p in "ABCDEFGHI"]
    points_b = {key(r): _band(float(r["j_max"]), 0.6, 1 if r["value"] == '"D"' else 0) for r in points}
    variants = [_row(v, p, j=j, t=0.6, status="not_started" if (v, p) == ("synthesis", "A") else "ok")
                for p in "ABC" for v, j in (("BC", 296.0), ("compensation", 60.0), ("synthesis", 37.0))]
    variants_b = {key(r): _band(float(r["j_max"]), 0.6, 1 if r["point"] == "B" else 0) for r in variants}
    jobs = [(sweep_figure, ("MG1: motors.mg1_torque_ratio", "motors.mg1_torque_ratio", ratio, 1.0, folder / "b1.png",
                            None, bands)),
            (sweep_figure, ("Validity: MG1", "motors.mg1_torque_ratio", ratio, 1.0, folder / "b2.png", None, bands,
                            pred, released)),
            (sweep_figure, ("Compensation", "control.compensation", onoff, False, folder / "b3.png", None, onoff_b,
                            onoff_b, {key(onoff[1]): {"j_max": 61.05, "t_start": 0.636}})),
            (sweep_figure, ("Rate limit", "control.torque_rate_limit_Nm_s", rate, "none", folder / "b4.png", None,
                            rate_b)),
            (sweep_figure, ("Points", "operating_point.name", points, "C", folder / "b5.png", conds, points_b)),
            (variant_figure, ("Variants", variants, folder / "b6.png", conds, variants_b))]
    with figure_check.checked() as found:
        draw_figures(jobs, workers=1)
    figs = _saved(found)
    for fig in figs:
        for a in fig.axes:
            labels = a.get_legend_handles_labels()[1]
            assert BAND in labels
            top = max([ln.get_ydata().max() for ln in a.lines if ln.get_marker() in ("o", "D")]
                      + [c.get_paths()[0].vertices[:, 1].max() for c in a.collections if c.get_paths()])
            assert top < 0.92 * a.get_ylim()[1]                       # the band and its markers below the top edge
    one = figs[0]
    for a in one.axes:
        fill = next(c for c in a.collections if c.get_label() == BAND)
        assert fill.get_paths()[0].vertices[:, 1].max() == pytest.approx(max(
            b[a.get_ylabel().split()[0]]["q95"] for b in bands.values() if b[a.get_ylabel().split()[0]]))
        edge = {ln.get_gid() for ln in a.lines if ln.get_marker() == "v"}
        assert edge == {f"{NO_START} (16/16 draws)", "3/16 draws no start"}
        assert {NO_START, DRAWS_NO_START} <= set(a.get_legend_handles_labels()[1])
    assert "3/16 draws no start" in _texts(one)
    assert {PREDICTIVE, RELEASED} <= set(figs[1].axes[0].get_legend_handles_labels()[1])
    assert {PREDICTIVE, RELEASED} <= set(figs[2].axes[0].get_legend_handles_labels()[1])
    assert any(type(c).__name__ == "ErrorbarContainer" for c in figs[5].axes[0].containers)   # bars: error bars


def test_variant_colours_are_fixed_by_name():
    a = variant_colours(["BC", "x", "synthesis", "y"])
    b = variant_colours(["synthesis", "y", "BC", "x", "z"])
    assert a["BC"] == b["BC"] and a["synthesis"] == b["synthesis"]
    assert len(set(b.values())) == 5


# --- sensitivity ---------------------------------------------------------------------------------

def _outcome(method, output, n=17, seed=3):
    rng = np.random.default_rng(seed)
    keys = [f"engine.factor_{k}" if k % 3 else f"battery.factor_{k}" for k in range(n)]
    mu = np.abs(rng.lognormal(2.5, 1.2, n))
    ind = {k: {"mu_star": m, "mu_star_conf": 0.2 * m, "sigma": m * rng.uniform(0.6, 2.5),
               "S1": s1, "S1_conf": 0.03, "ST": s1 + rng.uniform(0, 0.2), "ST_conf": 0.05}
           for k, m, s1 in zip(keys, mu, np.clip(rng.normal(0.05, 0.1, n), 0, None))}
    meas = "mu_star" if method == "morris" else "ST"
    return SimpleNamespace(indices=ind, output=output, groups_used=160, method=method,
                           ranking=lambda: sorted(ind, key=lambda k: -ind[k][meas]))


def test_sensitivity_figures_are_legible(folder):
    from twin.workflows.sensitivity.report import morris_figure, sobol_figure
    with figure_check.checked() as found:
        morris_figure(_outcome("morris", "j_max"), "[m/s³]", folder / "morris.png")
        sobol_figure(_outcome("sobol", "j_max"), folder / "sobol.png")
    _saved(found)


# --- optimize ------------------------------------------------------------------------------------

def _study(points):
    """An in-memory Optuna study of finished trials: per point (j_max, t_start)."""
    import optuna
    from optuna.distributions import FloatDistribution
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(directions=["minimize", "minimize"])
    for k, pp in enumerate(points):
        j, t = max(v[0] for v in pp.values()), max(v[1] for v in pp.values())
        study.add_trial(optuna.trial.create_trial(
            params={"control.scurve_a": 10.0 + k}, distributions={"control.scurve_a": FloatDistribution(1, 500)},
            values=[j, t], user_attrs={"result": {"per_point": {p: list(v) for p, v in pp.items()}}}))
    return study


def test_pareto_figure_counts_what_it_draws_and_steps_its_front(folder):
    from twin.workflows.optimize.report import pareto_figure
    end = 3.0
    rng = np.random.default_rng(1)
    trials = [{"A": (float(j), float(t)), "C": (0.5 * float(j), 0.5 * float(t))}
              for j, t in zip(rng.uniform(30, 120, 40), rng.uniform(0.5, 1.4, 40))]
    trials += [{"A": (200.0, 1.6), "C": (50.0, 0.6)}] * 3                     # three trials at one point
    trials += [{"A": (40.0, end - 0.17), "C": (20.0, 0.5)}] * 2              # a start at A did not happen
    spec = SimpleNamespace(objective="j_max", points=["A", "C"], uncertain=[], robust=None, draws=1, title="Start settings",
                           t_start_max=1.05, mode="pareto")
    ref = lambda pp: SimpleNamespace(per_point=lambda end: pp,                     # noqa: E731
                                     worst=lambda end: (max(v[0] for v in pp.values()), max(v[1] for v in pp.values())),
                                     no_start=lambda: {p: 1 for p, v in pp.items() if v[1] >= end - 0.3})
    refs = {"BC": ref({"A": (296.0, 2.08), "C": (108.0, 0.62)}), "synthesis": ref({"A": (37.6, end - 0.17)}),
            "optimum": ref({"A": (34.6, 0.885)})}
    with figure_check.checked() as found:
        pareto_figure(folder / "pareto.png", spec, _study(trials), refs, end)
    fig = _saved(found)[0]
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    n_bad = sum(1 for pp in trials[:40] if max(v[1] for v in pp.values()) > 1.05) + 3
    assert any(lab.startswith(f"infeasible: {n_bad} trials at {n_bad - 2} points") for lab in labels), labels
    assert any(lab.startswith("no start at some point (off the t_start axis): 2 trials at 1 point") for lab in labels)
    assert "synthesis: 37.6 m/s³, no start" in labels
    ax = fig.axes[0]
    assert ax.get_xlim()[1] < 2.5                                          # not stretched to the censored 2.83 s
    front = next(ln for ln in ax.lines if ln.get_label().startswith("Pareto front"))
    assert front.get_drawstyle() == "steps-post"


# --- tune ------------------------------------------------------------------------------------------

def test_tune_figure_names_every_step_size(folder):
    from dataclasses import replace

    from twin.workflows.tune.ladder import Setting
    from twin.workflows.tune.recommend import Recommendation, Row, Tolerances, evaluate
    from twin.workflows.tune.report import plot_error_vs_cost
    base = Setting("generalized_alpha", 5e-4, 0.8, 1e-3, 5e-4)
    tol = Tolerances(t_start=1e-3)
    rows = []
    for integ, steps in (("generalized_alpha", (5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2e-3)),
                         ("trapezoidal", (1e-4, 2.5e-4, 1e-3)), ("rk44", (2e-5, 2.5e-5))):
        for h in steps:
            for rho in ((0.0, 0.8) if integ == "generalized_alpha" else (0.8,)):
                e = 30.0 * h * (1.5 if rho == 0.0 else 1.0) if integ != "rk44" else 1e-7
                rows.append(evaluate(Row(setting=replace(base, integrator=integ, step_s=h, spectral_radius=rho),
                                         status="ok", wall_s=2e-5 / h * (1.3 if integ == "rk44" else 1.0), j_max=30.0,
                                         errors={"j_max": e, "jerk": 3 * e, "speed": e / 3, "accel": 2 * e,
                                                 "t_start": 0.0}), tol))
    rows.append(Row(setting=replace(base, integrator="rk44", step_s=5e-5), status="diverged", message="t = 0.001 s"))
    ref = Row(setting=replace(base, integrator="rk44", step_s=1e-5), is_reference=True, wall_s=2.1, j_max=30.0)
    ok = [r for r in rows if r.qualifies]
    from twin.workflows.tune.session import TuneReport
    rep = TuneReport("baseline.toml", "mean", ref, rows, tol, Recommendation(min(ok, key=lambda r: r.wall_s), "x"), 5.0)
    with figure_check.checked() as found:
        plot_error_vs_cost(rep, folder / "tune.png")
    fig = _saved(found)[0]
    steps = {f"{r.setting.step_s:g}" for r in rows if r.ran}
    for a in fig.axes:
        assert {t.get_text() for t in a.texts} >= steps | {"diverged rk44 h=5e-05"}


# --- modes -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", list(CASES))
def test_campbell_figure_is_legible(runs, folder, case):
    from twin.workflows.modes import modes as M
    from twin.workflows.modes.report import campbell
    res = runs[case]
    a = M.analyse(res.scenario, res)
    with figure_check.checked() as found:
        campbell(a, folder / "campbell.png", "baseline" + "".join(f", {k} = {v}" for k, v in CASES[case].items()))
    fig = _saved(found)[0]
    speed = fig.axes[1]
    assert speed.get_ylim()[1] >= float(np.max(a["w"])) * M.RPM            # the whole speed trace shown
