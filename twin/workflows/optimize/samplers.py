"""Which Optuna sampler finds the better front of this problem per evaluation, and do two seeds agree?

    python -m twin.workflows.optimize.samplers [SPEC] [--samplers nsga2,tpe,random] [--seeds 1,2] [--trials 96]
        [--batch 16] [--out results/optimize/samplers] [--workers N] [--set key=value]... [--evaluator M:F]

Each (sampler, seed) searches the spec (default scenarios/optimize/default.toml) by run_optimize, with one
budget for all, into OUT/<sampler>-s<seed>/ (its spec: OUT/specs/). A rerun skips a finished search and
resumes an interrupted one; one whose budget, spec, overrides or evaluator changed starts again. From each
trials.csv in trial order (a failed trial is an evaluation that adds no point; an interrupted one does not
count): the hypervolume after each evaluation of the front of (worst j_max, worst t_start) over the complete
trials, feasible or not, axes divided by the reference point REF (the box [0, 350 m/s^3] x [0, 3 s] is 1);
and the optimum, the least worst j_max within the spec's t_start_max. OUT/samplers.md, OUT/samplers.png.

Not offered: Optuna's GPSampler needs torch, and CmaEsSampler refuses a study of two objectives.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import sys
from pathlib import Path

from twin import outdir
from twin.errors import HevtwinError
from twin.scenario import parse_override, read_toml

from .optimize import SAMPLERS, load_spec, run_optimize

DEFAULT_SPEC = Path(__file__).resolve().parents[3] / "scenarios" / "optimize" / "default.toml"
REF = (350.0, 3.0)                  # reference point: worst j_max [m/s^3], worst t_start [s]
AGREE = (0.05, 0.10)                # seeds agree: final hypervolumes within 5 %, optima's worst j_max within 10 %
RECORD, REPORT, FIGURE = "samplers.json", "samplers.md", "samplers.png"
REPORT_ONLY = ("robustness",)       # spec tables left out of each search (they re-run its optimum, not search)


def hypervolume(points, ref=(1.0, 1.0)) -> float:
    """Area dominated by ``points`` (both minimised) inside the box below ``ref``."""
    hv, y_min = 0.0, ref[1]
    for x, y in sorted(p for p in points if p[0] < ref[0] and p[1] < ref[1]):
        if y < y_min:
            hv += (ref[0] - x) * (y_min - y)
            y_min = y
    return hv


def evaluations(trials_csv: Path, budget: int) -> list[tuple[int, tuple[float, float] | None]]:
    """The first ``budget`` evaluations: (trial number, (worst j_max, worst t_start) or None if failed)."""
    with trials_csv.open(encoding="utf-8") as fh:
        rows = sorted(csv.DictReader(fh), key=lambda r: int(r["trial"]))
    out = []
    for r in rows:
        if r["state"] == "COMPLETE":
            out.append((int(r["trial"]), (float(r["j_max_worst"]), float(r["t_start_worst"]))))
        elif r["state"] == "FAIL" and "interrupted" not in r["error"]:
            out.append((int(r["trial"]), None))
    return out[:budget]


def hv_curve(evals, ref=REF) -> list[float]:
    """Normalised hypervolume after each evaluation."""
    pts, curve = [], []
    for _, v in evals:
        if v is not None:
            pts.append((v[0] / ref[0], v[1] / ref[1]))
        curve.append(hypervolume(pts))
    return curve


def front(evals) -> list[tuple[float, float]]:
    vals = [v for _, v in evals if v is not None]
    return sorted({v for v in vals if not any(o[0] <= v[0] and o[1] <= v[1] and o != v for o in vals)})


def optimum(evals, bound: float | None):
    """(trial, worst j_max, worst t_start) of the least worst j_max within the bound, or None."""
    ok = [(n, v[0], v[1]) for n, v in evals if v is not None and (bound is None or v[1] <= bound)]
    return min(ok, key=lambda o: (o[1], o[0])) if ok else None


def search_tree(spec_path: Path) -> dict:
    """The spec's tree less the report-only re-evaluations that do not change the search ([robustness])."""
    return {k: v for k, v in read_toml(spec_path, "optimize spec").items() if k not in REPORT_ONLY}


def spec_text(spec_path: Path, tree: dict, sampler: str, seed: int, trials: int, batch: int) -> str:
    """The spec ``tree`` with its sampler, seed and budget replaced (base made absolute; same study name)."""
    tree = dict(tree)
    tree.update(name=str(tree.get("name", spec_path.stem)), sampler=sampler, seed=seed, trials=trials, batch=batch,
                base=str((spec_path.parent / tree["base"]).resolve()))
    tree["title"] = f"{tree.get('title', tree['name'])} ({sampler}, seed {seed})"
    if "posterior_file" in tree.get("robust", {}):          # relative to the spec: made absolute, as base
        tree["robust"] = {**tree["robust"],
                          "posterior_file": str((spec_path.parent / tree["robust"]["posterior_file"]).resolve())}

    def val(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{json.dumps(k)} = {val(x)}" for k, x in v.items()) + " }" if v else "{}"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return ("true" if v else "false") if isinstance(v, bool) else repr(v) if isinstance(v, float) else json.dumps(v)
    lines = [f"{k} = {val(v)}" for k, v in tree.items() if not isinstance(v, dict)]
    for k, table in ((k, v) for k, v in tree.items() if isinstance(v, dict)):
        lines += [f"\n[{json.dumps(k)}]"] + [f"{json.dumps(kk)} = {val(v)}" for kk, v in table.items()]
    text = "\n".join(lines) + "\n"
    import tomllib
    if tomllib.loads(text) != tree:
        raise HevtwinError(f"{spec_path}: cannot rewrite it with another sampler (a value TOML cannot round-trip)")
    return text


def run_all(spec_path, samplers, seeds, out, trials=96, batch=16, workers=None, overrides=None, evaluator=None,
            force=False, progress=None) -> list[dict]:
    """Every (sampler, seed) search (skipped when finished); one summary dict each, from its trials.csv."""
    if unknown := [s for s in samplers if s not in SAMPLERS]:
        raise HevtwinError(f"--samplers: unknown sampler {unknown[0]!r} (known: {', '.join(SAMPLERS)})")
    if not samplers or not seeds or min(seeds) < 0:
        raise HevtwinError("--samplers and --seeds: give at least one of each (seeds >= 0)")
    spec_path = Path(spec_path)
    spec = load_spec(spec_path, overrides, trials, batch, with_robustness=False)   # one line, before any run
    out = outdir.claim(out, force, (RECORD, REPORT, FIGURE))
    records = json.loads((out / RECORD).read_text()) if (out / RECORD).is_file() else {}
    tree = search_tree(spec_path)                               # read once: every search gets the same spec
    config = {"trials": spec.trials, "batch": spec.batch, "evaluator": evaluator,
              "overrides": {k: repr(v) for k, v in (overrides or {}).items()}, "spec": str(spec_path.resolve()),
              "spec_sha256": hashlib.sha256(json.dumps(tree, sort_keys=True).encode()).hexdigest()}
    runs, save = [], lambda: outdir.write_text(out / RECORD, json.dumps(records, indent=1) + "\n")
    for sampler in samplers:
        for seed in seeds:
            name = f"{sampler}-s{seed}"
            rec, folder = records.get(name), out / name
            same = rec is not None and rec["config"] == config
            table = folder / "trials.csv"
            if not (same and rec["done"] and table.is_file() and len(evaluations(table, spec.trials)) >= spec.trials):
                resume = same and (folder / "optuna.db").is_file()
                print(f"samplers: {name}: {'resuming' if resume else 'searching'} ({spec.trials} trials)",
                      file=progress or sys.stderr)
                rec = {"config": config, "done": False, "wall_s": rec["wall_s"] if resume else 0.0,
                       "resumed": resume}       # wall_s: the finished sessions' (an interrupted one's is lost)
                records[name] = rec
                save()
                own = outdir.write_text(out / "specs" / f"{name}.toml",
                                        spec_text(spec_path, tree, sampler, seed, spec.trials, spec.batch))
                s = run_optimize(own, out=folder, workers=workers, resume=resume, trials=spec.trials, batch=spec.batch,
                                 overrides=overrides, evaluator=evaluator, progress=progress, force=force)
                rec.update(done=True, wall_s=rec["wall_s"] + s.wall_s, executed=s.executed)
                save()
            ev = evaluations(table, spec.trials)
            runs.append({"sampler": sampler, "seed": seed, "name": name, "evals": ev, "hv": hv_curve(ev),
                         "optimum": optimum(ev, spec.t_start_max), "front": front(ev), "wall_s": rec["wall_s"],
                         "resumed": rec["resumed"], "failed": sum(v is None for _, v in ev)})
    write_report(out, spec, runs, evaluator)
    return runs


def write_report(out: Path, spec, runs: list[dict], evaluator) -> None:
    n = spec.trials
    lines = [f"# Sampler comparison: {spec.title}", "",
             f"`python -m twin.workflows.optimize.samplers` on `{spec.path.name}`: every sampler and seed searched "
             f"with {n} trials in batches of {spec.batch} ({spec.runs_per_trial} runs each, points "
             f"{', '.join(spec.points)}; {'evaluator ' + evaluator if evaluator else 'the twin'}), starting from "
             f"the [compare] settings. Hypervolume (HV) of the front of all complete trials, axes divided by the "
             f"reference point worst j_max {REF[0]:g} m/s^3, worst t_start {REF[1]:g} s (the box is 1). Optimum: "
             f"the least worst j_max with worst t_start <= {spec.t_start_max} s.", "",
             "| sampler | seed | evaluations (failed) | HV at 1/4 | HV at 1/2 | final HV | mean HV over evaluations "
             "| optimum worst j_max [m/s^3] | its worst t_start [s] | its trial | wall time [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        hv, o = r["hv"], r["optimum"]
        at = lambda k: f"{hv[max(k, 1) - 1]:.4f}" if len(hv) >= k else "-"   # noqa: E731
        opt = ("none feasible", "-", "-") if o is None else (f"{o[1]:.2f}", f"{o[2]:.3f}", str(o[0]))
        lines.append(f"| {r['sampler']} | {r['seed']} | {len(hv)} ({r['failed']}) | {at(n // 4)} | {at(n // 2)} | "
                     f"{at(len(hv)) if hv else '-'} | {sum(hv) / max(len(hv), 1):.4f} | {' | '.join(opt)} | "
                     f"{r['wall_s']:.0f}{' (resumed)' if r['resumed'] else ''} |")
    lines += ["", f"Seeds agree when the final HVs differ by at most {100 * AGREE[0]:g} % and the optima's worst "
              f"j_max by at most {100 * AGREE[1]:g} % (|a - b| over their mean; with more seeds, max - min):", ""]
    rel = lambda v: (max(v) - min(v)) / (sum(v) / len(v)) if len(v) > 1 and sum(v) else float("nan")  # noqa: E731
    shared = {}                         # seed -> how many evaluations every sampler shares at the start
    for seed in dict.fromkeys(r["seed"] for r in runs):
        rs = [r for r in runs if r["seed"] == seed]
        shared[seed] = 0 if len(rs) < 2 else next(
            (i for i, vs in enumerate(zip(*(r["evals"] for r in rs))) if len({v for _, v in vs}) > 1),
            min(len(r["evals"]) for r in rs))
    mean = {}
    for s, rs in ((s, [r for r in runs if r["sampler"] == s]) for s in dict.fromkeys(r["sampler"] for r in runs)):
        hv = [r["hv"][-1] for r in rs if r["hv"]]
        js = [r["optimum"][1] for r in rs if r["optimum"]]
        tails = [r["hv"][shared[r["seed"]]:] for r in rs]
        mean[s] = (sum(sum(t) / max(len(t), 1) for t in tails) / len(rs), sum(hv) / max(len(hv), 1))
        dh, dj = (rel(hv), rel(js)) if len(hv) == len(js) == len(rs) else (float("nan"),) * 2
        verdict = "one seed" if len(rs) < 2 else "agree" if dh <= AGREE[0] and dj <= AGREE[1] else "do not agree"
        lines.append(f"- **{s}** (seeds {', '.join(str(r['seed']) for r in rs)}): final HV differ by {100 * dh:.1f} %, "
                     f"optima's worst j_max by {100 * dj:.1f} %: {verdict}")
    lines += [""] + [f"With seed {seed} the samplers' first {k} evaluations are the same settings (the enqueued "
                     f"[compare] settings, then the same random start); they differ in the last {n - k}."
                     for seed, k in shared.items() if k]
    order = sorted(mean, key=lambda s: -mean[s][0])
    lines.append("Per evaluation once the samplers diverge (HV averaged over those evaluations and the seeds): "
                 + " > ".join(f"{s} {mean[s][0]:.4f}" for s in order) + "; final HV (mean of the seeds): "
                 + ", ".join(f"{s} {mean[s][1]:.4f}" for s in order) + ".")
    lines += ["", f"![hypervolume against evaluations]({FIGURE})", ""]
    outdir.write_text(out / REPORT, "\n".join(lines))
    draw(out / FIGURE, spec, runs, min(shared.values(), default=0))


def draw(path: Path, spec, runs: list[dict], shared: int = 0) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.6), layout="constrained")
    colour = {s: f"C{i}" for i, s in enumerate(dict.fromkeys(r["sampler"] for r in runs))}
    styles = {s: st for s, st in zip(dict.fromkeys(r["seed"] for r in runs), ("-", "--", ":", "-."))}
    for r in runs:
        kw = dict(color=colour[r["sampler"]], ls=styles.get(r["seed"], "-"), label=f"{r['sampler']}, seed {r['seed']}")
        a.plot(range(1, len(r["hv"]) + 1), r["hv"], lw=1.6, **kw)
        if r["front"]:                  # in t_start order: a staircase
            b.step(*zip(*sorted((t, j) for j, t in r["front"])), where="post", marker="o", ms=3, lw=1.2, **kw)
    for k in range(spec.batch, spec.trials, spec.batch):
        a.axvline(k, color="0.85", lw=0.6, zorder=0)
    if shared:
        a.axvspan(0.5, shared + 0.5, color="0.93", zorder=-1, label=f"first {shared}: the same settings for all")
    low = [r["hv"][spec.batch - 1] for r in runs if len(r["hv"]) >= spec.batch]
    if low and len(runs[0]["hv"]) > 2 * spec.batch:           # zoom on the search after the first batch
        a.set_ylim(min(low) - 0.02, max(r["hv"][-1] for r in runs) + 0.01)
    a.set(xlabel="evaluations (trials, in trial order; grid: batches)", ylabel="hypervolume (normalised)",
          title=f"hypervolume, reference {REF[0]:g} m/s³, {REF[1]:g} s (y zoomed)")
    if spec.t_start_max is not None:
        b.axvline(spec.t_start_max, color="k", ls="--", lw=0.8, label=f"t_start_max {spec.t_start_max} s")
    b.set(xlabel="worst t_start [s]", ylabel="worst j_max [m/s³]", yscale="log", title="final fronts")
    for ax in (a, b):
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    outdir.savefig(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.workflows.optimize.samplers", description=__doc__.split("\n")[0])
    ap.add_argument("spec", nargs="?", default=str(DEFAULT_SPEC))
    ap.add_argument("--samplers", default="nsga2,tpe,random", help=f"comma-separated, of {', '.join(SAMPLERS)}")
    ap.add_argument("--seeds", default="1,2", help="comma-separated sampler seeds")
    for flag, default in (("--trials", 96), ("--batch", 16), ("--workers", None)):
        ap.add_argument(flag, type=int, default=default, metavar="N")
    ap.add_argument("--out", default="results/optimize/samplers", metavar="DIR")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key in every run")
    ap.add_argument("--evaluator", metavar="MODULE:FUNCTION", help="a stand-in for the twin (tests)")
    ap.add_argument("--force", action="store_true", help="write into a non-empty folder hevtwin did not make")
    a = ap.parse_args(argv)
    try:
        try:
            seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
        except ValueError:
            raise HevtwinError(f"--seeds: expected integers, got {a.seeds!r}") from None
        runs = run_all(a.spec, [s.strip() for s in a.samplers.split(",") if s.strip()], seeds, a.out, a.trials,
                       a.batch, a.workers, dict(parse_override(s) for s in a.set or []), a.evaluator, a.force)
    except HevtwinError as exc:
        print(f"samplers: error: {exc}", file=sys.stderr)
        return 2
    for r in runs:
        o = r["optimum"]
        print(f"{r['name']:>10}: final HV {r['hv'][-1] if r['hv'] else float('nan'):.4f}, optimum "
              + ("none feasible" if o is None else f"{o[1]:.2f} m/s^3 at {o[2]:.3f} s (trial {o[0]})"))
    print(f"report  {Path(a.out) / REPORT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
