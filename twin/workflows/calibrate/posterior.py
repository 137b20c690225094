"""Bayesian calibration: a posterior over the declared parameters, not one point.

    hevtwin calibrate --posterior [--design N] [--rounds R] [--out DIR]

The model of the study's numbers (Kennedy and O'Hagan's form, with the discrepancy as one
variance per family of numbers, estimated jointly with the parameters):

    log y_i = log f_i(theta) + e_i,   e_i ~ N(0, sigma_fam(i)^2 + s_i(theta)^2)

f_i is the twin's value of number i at parameters theta (j_max or t_start of one case),
sigma_jmax and sigma_tstart the model discrepancy of each family (the twin is not the study's
model: without this term the posterior would be overconfident), s_i the emulator's own
predictive standard deviation. The published orderings (A has the largest jerk of A-I; E the
smallest jerk and start time) enter as probit factors on the same scale, and every case must
start (the study reports a start at every value): the probability of that, from a classifier over
the runs, multiplies the likelihood. Priors: uniform on the declared ranges of
scenarios/data/calibration.toml; log-uniform on [0.01, 0.5] for each sigma.

Sampling: direct MCMC would cost one evaluation (19 runs, ~1.2 s on 2 cores) per likelihood, and
an ensemble sampler needs ~10^5 of them. So the twin's numbers are emulated: a Gaussian process
per output (scikit-learn, Matern 5/2 with one length scale per parameter, plus noise) over a
sequential design -- a Latin hypercube of the whole prior box, then points drawn from the current
posterior, refitted each round -- and emcee's ensemble sampler runs on the emulator. The
emulator's error is measured on design points it was not fitted to (the last round's, which lie
where the posterior is), and reported.

Output (``--out``, default scenarios/data/): posterior.csv (draws: one row each, the parameters
and the two sigmas; every command reads it: twin.calibrated.posterior_draws), posterior.json
(sampler diagnostics: acceptance, autocorrelation time, effective sample size, split R-hat;
emulator validation; run counts and wall times), posterior_corner.png, and design.jsonl (every
evaluated design point, appended as it finishes: an interrupted calibration resumes from it).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from twin.errors import HevtwinError

from .calibration import Objective, spec

FAMILIES = ("j_max", "t_start")
CHUNK = 16                      # design points evaluated (and logged) together
SIGMA_RANGE = (0.01, 0.5)


def _need(module: str):
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError:
        raise HevtwinError(f"calibrate --posterior needs {module.split('.')[0]}: "
                           "pip install -e \".[posterior]\"") from None


# --- the problem ----------------------------------------------------------------------------------
class Problem:
    """The declared parameters, the published numbers and orderings, and the run outputs that
    the emulator must predict (every target run's j_max and t_start)."""

    def __init__(self, sp: dict):
        self.params = sp["parameters"]
        self.names = list(self.params)
        self.lo = np.array([self.params[n]["lo"] for n in self.names], dtype=float)
        self.hi = np.array([self.params[n]["hi"] for n in self.names], dtype=float)
        self.targets = sp["targets"]
        self.orderings = sp.get("constraints", {}).get("orderings", [])
        self.outputs = [(t, m) for t in self.targets for m in FAMILIES]           # run x metric
        self.numbers = [(i, t, m, float(self.targets[t][m])) for i, (t, m) in enumerate(self.outputs)
                        if m in self.targets[t]]
        self.cases = [t for t in self.targets if any(m in self.targets[t] for m in FAMILIES)]

    def u_of(self, values: dict) -> np.ndarray:
        return (np.array([values[n] for n in self.names]) - self.lo) / (self.hi - self.lo)

    def values_of(self, u: np.ndarray) -> dict:
        return dict(zip(self.names, map(float, self.lo + np.clip(u, 0, 1) * (self.hi - self.lo))))

    def row(self, achieved: dict) -> tuple[np.ndarray, bool]:
        """(log of every output, nan where the run gave none; whether every case started)."""
        y = np.full(len(self.outputs), np.nan)
        for k, (t, m) in enumerate(self.outputs):
            v = achieved.get(t, {}).get(m)
            if v is not None and isinstance(v, (int, float)) and math.isfinite(v) and v > 0:
                y[k] = math.log(v)
        started = all(achieved.get(t, {}).get("status") == "ok" for t in self.cases)
        return y, started


# --- the design ----------------------------------------------------------------------------------
def read_design(path: Path, prob: Problem) -> tuple[list[np.ndarray], list[dict]]:
    """Design points evaluated so far (design.jsonl), for the declared parameters only."""
    us, achieved = [], []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                h = json.loads(line)
            except json.JSONDecodeError:          # a line cut by an interruption
                continue
            if set(h.get("values", {})) == set(prob.names):
                us.append(prob.u_of(h["values"]))
                achieved.append(h["achieved"])
    return us, achieved


def evaluate(prob: Problem, us: list[np.ndarray], pool, log, design_path: Path) -> list[dict]:
    """The twin at every point (all target runs in one parallel batch), logged to design.jsonl."""
    obj = Objective(prob.names, prob.lo, prob.hi, prob.targets, pool, log, None, design_path)
    for k in range(0, len(us), CHUNK):          # logged chunk by chunk: an interruption loses one chunk
        obj.residual_many(us[k:k + CHUNK])
    return [h["achieved"] for h in obj.history]


# --- the emulator ---------------------------------------------------------------------------------
class Emulator:
    """One Gaussian process per output (log value) and a classifier of 'every case started'."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, started: np.ndarray, seed: int = 0):
        import warnings
        gp = _need("sklearn.gaussian_process")
        kernels = _need("sklearn.gaussian_process.kernels")
        from sklearn.exceptions import ConvergenceWarning
        with warnings.catch_warnings():        # a length scale at its bound: that parameter does not matter
            warnings.simplefilter("ignore", ConvergenceWarning)
            self._fit(X, Y, started, seed, gp, kernels)

    def _fit(self, X, Y, started, seed, gp, kernels):
        d = X.shape[1]
        self.gps = []
        for k in range(Y.shape[1]):
            ok = np.isfinite(Y[:, k])
            kern = (kernels.ConstantKernel(1.0, (1e-3, 1e3))
                    * kernels.Matern(length_scale=np.full(d, 0.5), length_scale_bounds=(1e-2, 1e2), nu=2.5)
                    + kernels.WhiteKernel(1e-4, (1e-8, 1e-1)))
            g = gp.GaussianProcessRegressor(kern, normalize_y=True, n_restarts_optimizer=1, random_state=seed)
            g.fit(X[ok], Y[ok, k])
            self.gps.append(g)
        self.p_start_const = None
        if started.all() or not started.any():
            self.p_start_const = 1.0 if started.all() else 0.0
        else:
            kern = kernels.ConstantKernel(1.0) * kernels.RBF(length_scale=np.full(d, 0.5),
                                                             length_scale_bounds=(1e-2, 1e2))
            self.clf = gp.GaussianProcessClassifier(kern, random_state=seed).fit(X, started.astype(int))

    def predict(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean, sd) of every output's log value at the points U (n x d)."""
        ms, ss = zip(*(g.predict(U, return_std=True) for g in self.gps))
        return np.column_stack(ms), np.column_stack(ss)

    def p_start(self, U: np.ndarray) -> np.ndarray:
        if self.p_start_const is not None:
            return np.full(len(U), self.p_start_const)
        return self.clf.predict_proba(U)[:, 1]


# --- the posterior --------------------------------------------------------------------------------
def log_posterior(prob: Problem, emu: Emulator, Z: np.ndarray) -> np.ndarray:
    """Log posterior (up to a constant) of walkers Z = [u (d), log sigma_jmax, log sigma_tstart]."""
    from scipy.stats import norm
    Z = np.atleast_2d(Z)
    d = len(prob.names)
    U, ls = Z[:, :d], Z[:, d:]
    lo, hi = map(math.log, SIGMA_RANGE)
    inside = np.all((U >= 0) & (U <= 1), axis=1) & np.all((ls >= lo) & (ls <= hi), axis=1)
    out = np.full(len(Z), -np.inf)
    if not inside.any():
        return out
    Ui, sig = U[inside], np.exp(ls[inside])
    mu, sd = emu.predict(Ui)
    lp = np.zeros(len(Ui))
    for k, t, m, y in prob.numbers:
        s2 = sig[:, FAMILIES.index(m)] ** 2 + sd[:, k] ** 2
        lp += -0.5 * (mu[:, k] - math.log(y)) ** 2 / s2 - 0.5 * np.log(2 * math.pi * s2)
    index = {tm: k for k, tm in enumerate(prob.outputs)}
    for o in prob.orderings:
        fam = FAMILIES.index(o["metric"])
        v = mu[:, index[(o["run"], o["metric"])]]
        others = np.column_stack([mu[:, index[(a, o["metric"])]] for a in o["among"] if a != o["run"]])
        lead = v - others.max(axis=1) if o["extreme"] == "max" else others.min(axis=1) - v
        lp += norm.logcdf(lead / sig[:, fam])
    lp += np.log(np.clip(emu.p_start(Ui), 1e-12, 1.0))
    out[inside] = lp                  # the priors: uniform in u, log-uniform in sigma (flat in log sigma)
    return out


def sample(prob: Problem, emu: Emulator, u_start: np.ndarray, walkers: int, steps: int, burn: int,
           seed: int) -> tuple[np.ndarray, dict]:
    """emcee on the emulator from a ball around ``u_start``: (flat chain after burn-in, diagnostics)."""
    emcee = _need("emcee")
    d = len(prob.names) + 2
    rng = np.random.default_rng(seed)
    z0 = np.concatenate([u_start, [math.log(0.1), math.log(0.05)]])
    p0 = z0 + 0.02 * rng.standard_normal((walkers, d))
    p0[:, :-2] = np.clip(p0[:, :-2], 0.001, 0.999)
    s = emcee.EnsembleSampler(walkers, d, lambda Z: log_posterior(prob, emu, Z), vectorize=True,
                              moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)])
    s.random_state = np.random.RandomState(int(rng.integers(2**31))).get_state()    # reproducible
    s.run_mcmc(p0, steps, progress=False)
    keep = live_walkers(s.get_log_prob(discard=burn))
    chain = s.get_chain(discard=burn)[:, keep]               # (steps - burn, kept walkers, d)
    import logging
    logging.getLogger("emcee").setLevel(logging.ERROR)      # a short chain's estimate: recorded below, not shouted
    tau = emcee.autocorr.integrated_time(chain, quiet=True)
    diag = {"walkers": walkers, "steps": steps, "burn_in": burn, "walkers_dropped": int(walkers - keep.sum()),
            "acceptance": float(np.mean(s.acceptance_fraction[keep])),
            "autocorr_time": [float(x) for x in tau],
            "ess": [float(chain.shape[0] * keep.sum() / x) for x in tau],
            "rhat": [float(x) for x in split_rhat(chain)]}
    return chain.reshape(-1, d), diag


def live_walkers(log_prob: np.ndarray, gap: float = 10.0) -> np.ndarray:
    """The walkers to keep (log_prob: steps x walkers after burn-in): a walker whose mean log
    posterior lies more than ``gap`` below the median walker's is stuck in a region of negligible
    mass (the ensemble's moves cannot pull it out) and would pose as a second mode."""
    mean = log_prob.mean(axis=0)
    return mean >= np.median(mean) - gap


def split_rhat(chain: np.ndarray) -> np.ndarray:
    """Gelman-Rubin R-hat over the walkers, each split in two halves (chain: steps x walkers x d)."""
    n = chain.shape[0] // 2
    c = np.concatenate([chain[:n], chain[n:2 * n]], axis=1)        # n x 2w x d
    means = c.mean(axis=0)
    B = n * means.var(axis=0, ddof=1)
    W = c.var(axis=0, ddof=1).mean(axis=0)
    return np.sqrt(((n - 1) / n * W + B / n) / W)


# --- the command ----------------------------------------------------------------------------------
def sequential_posterior(prob: Problem, evaluate_points, u_first: np.ndarray, design_n: int, round_n: int,
                         rounds: int, walkers: int, steps: int, seed: int, log=print,
                         us: list | None = None, ach: list | None = None) -> dict:
    """The sequential design and the posterior on its emulator. ``evaluate_points(list of u)`` gives
    each point's achieved metrics {target: {j_max, t_start, status}} (the twin's runs, or a stand-in);
    ``us``/``ach``: points evaluated before (a resumed design), reused in order."""
    from scipy.stats import qmc
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):       # small matrices: BLAS threads only contend (20x slower on 2 loaded cores)
        return _sequential(prob, evaluate_points, u_first, design_n, round_n, rounds, walkers, steps, seed, log,
                           list(us or []), list(ach or []), qmc)


def _sequential(prob, evaluate_points, u_first, design_n, round_n, rounds, walkers, steps, seed, log, us, ach, qmc):
    rng = np.random.default_rng(seed)
    flat = None
    plan = [("latin hypercube of the prior box", design_n)] + [("posterior draws", round_n)] * rounds
    have = 0
    for r, (what, n) in enumerate(plan):
        have += n + (1 if r == 0 else 0)
        if len(us) < have:                     # this round's points not all evaluated yet
            need = have - len(us)
            if r == 0:
                new = [u_first] + list(qmc.LatinHypercube(d=len(prob.names), seed=seed).random(n))
                new = new[len(new) - need:]
            else:
                pick = flat[rng.choice(len(flat), size=need, replace=False), :len(prob.names)]
                new = list(np.clip(pick, 0.0, 1.0))
            log(f"round {r}: {what}, {need} points ({need * len(prob.targets)} runs)")
            ach += evaluate_points(new)
            us += new
        if r + 1 < len(plan) and len(us) >= have + plan[r + 1][1]:
            continue                           # the next round's points are in the design already
        X = np.array(us)
        rows = [prob.row(a) for a in ach]
        Y = np.array([y for y, _ in rows])
        started = np.array([s for _, s in rows])
        log(f"round {r}: emulator of {Y.shape[1]} outputs on {len(X)} points ({started.sum()} all started)")
        emu = Emulator(X, Y, started, seed=seed)
        flat, diag = sample(prob, emu, best_point(prob, emu, X), walkers, steps, steps // 3, seed + r)
    return {"us": us, "achieved": ach, "X": X, "Y": Y, "started": started, "emulator": emu,
            "flat": flat, "diagnostics": diag}


def best_point(prob: Problem, emu: Emulator, X: np.ndarray) -> np.ndarray:
    """The design point of highest posterior on the emulator (sigmas at 0.1, 0.05): the walkers' start."""
    Z = np.column_stack([X, np.full(len(X), math.log(0.1)), np.full(len(X), math.log(0.05))])
    return X[int(np.argmax(log_posterior(prob, emu, Z)))]


def emulator_validation(prob: Problem, X, Y, started, n_held: int, seed: int) -> dict:
    """Per output, the error of an emulator fitted without the last ``n_held`` design points on
    them (they lie where the posterior is): RMS in log units, its mean predicted sd, and the share
    within two predicted sd."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):
        held = Emulator(X[:-n_held], Y[:-n_held], started[:-n_held], seed=seed)
        mu, sd = held.predict(X[-n_held:])
    err = mu - Y[-n_held:]
    out = {}
    for k, (t, m) in enumerate(prob.outputs):
        ok = np.isfinite(err[:, k])
        if ok.any():
            out[f"{t}.{m}"] = {"rms_log": float(np.sqrt(np.mean(err[ok, k] ** 2))),
                               "mean_sd_log": float(np.mean(sd[ok, k])),
                               "within_2sd": float(np.mean(np.abs(err[ok, k]) <= 2 * sd[ok, k]))}
    return out


def calibrate_posterior(out: Path, design_n: int = 160, round_n: int = 100, rounds: int = 2,
                        walkers: int = 64, steps: int = 3000, draws: int = 400, workers: int | None = None,
                        log=print, seed: int = 3) -> dict:
    """The sequential design, the emulator, the posterior and its files (see the module docstring)."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp
    from twin import outdir
    prob = Problem(spec())
    design_path = out / "design.jsonl"
    outdir.adopt(design_path)
    t0 = time.perf_counter()
    us, ach = read_design(design_path, prob)
    before = len(us)
    u_fit = prob.u_of({n: p.get("value", 0.5 * (p["lo"] + p["hi"])) for n, p in prob.params.items()})
    with ProcessPoolExecutor(workers or mp.cpu_count(), mp_context=mp.get_context("spawn")) as pool:
        res = sequential_posterior(prob, lambda new: evaluate(prob, new, pool, log, design_path), u_fit,
                                   design_n, round_n, rounds, walkers, steps, seed, log, us, ach)
    n_held = round_n if rounds else max(len(res["us"]) // 5, 1)
    validation = emulator_validation(prob, res["X"], res["Y"], res["started"], n_held, seed)
    flat = res["flat"]
    picks = flat[np.linspace(0, len(flat) - 1, draws).round().astype(int)]
    n = len(res["us"])
    record = {"sampler": "emcee (ensemble, DE + snooker moves) on a Gaussian-process emulator (scikit-learn)",
              "design_points": n, "design_runs": n * len(prob.targets), "design_points_this_call": n - before,
              "design_points_all_started": int(res["started"].sum()), "rounds": rounds,
              "wall_s": time.perf_counter() - t0, "diagnostics": res["diagnostics"],
              "emulator_validation": validation, "parameters": prob.names, "draws": draws}
    write_draws(out / "posterior.csv", prob, picks, record)
    outdir.write_text(out / "posterior.json", json.dumps(record, indent=1) + "\n")
    corner_plot(out / "posterior_corner.png", prob, flat)
    return record


def write_draws(path: Path, prob: Problem, Z: np.ndarray, record: dict) -> None:
    from twin import outdir
    head = ("# Posterior draws of the calibration parameters (hevtwin calibrate --posterior; "
            "twin/workflows/calibrate/posterior.py): one draw per row, the declared parameters and the\n"
            "# model discrepancy of each family (sigma_j_max, sigma_t_start: log scale). "
            f"{record['design_points']} design points, {record['design_runs']} runs; "
            f"sampler: {record['sampler']}.\n")
    cols = prob.names + ["sigma_j_max", "sigma_t_start"]
    lines = [",".join(cols)]
    for z in Z:
        vals = list(prob.values_of(z[:len(prob.names)]).values()) + list(np.exp(z[len(prob.names):]))
        lines.append(",".join(repr(float(v)) for v in vals))
    outdir.write_text(path, head + "\n".join(lines) + "\n")


def corner_plot(path: Path, prob: Problem, flat: np.ndarray) -> None:
    corner = _need("corner")
    import matplotlib
    matplotlib.use("Agg")
    from twin import outdir
    labels = [n.split(".")[-1] for n in prob.names] + ["σ j_max", "σ t_start"]
    X = np.column_stack([prob.lo + flat[:, :len(prob.names)] * (prob.hi - prob.lo), np.exp(flat[:, len(prob.names):])])
    fig = corner.corner(X[:: max(1, len(X) // 20000)], labels=labels, label_kwargs={"fontsize": 7},
                        quantiles=[0.05, 0.5, 0.95], show_titles=False, plot_datapoints=False)
    for ax in fig.axes:
        ax.tick_params(labelsize=5)
    outdir.savefig(fig, path, dpi=80)
    import matplotlib.pyplot as plt
    plt.close(fig)


def record_section(rec: dict, out: Path) -> str:
    """docs/calibration.md's posterior section: the sampler, runs, diagnostics, emulator error."""
    d = rec["diagnostics"]
    v = rec["emulator_validation"]
    rms = sorted(v.items(), key=lambda kv: -kv[1]["rms_log"])
    names = rec["parameters"] + ["sigma_j_max", "sigma_t_start"]
    lines = ["## Posterior", "",
             f"`hevtwin calibrate --posterior`: {rec['sampler']}; {rec['design_points']} design points "
             f"({rec['design_runs']} runs, {rec['design_points_all_started']} with every case started), "
             f"{rec['rounds']} rounds after the first, {rec['wall_s'] / 60:.0f} min wall. {d['walkers']} walkers x "
             f"{d['steps']} steps ({d['burn_in']} burn-in), acceptance {d['acceptance']:.2f}. "
             f"{rec['draws']} draws in scenarios/data/posterior.csv.", "",
             "| parameter | autocorrelation time | effective samples | split R-hat |", "|---|---|---|---|"]
    lines += [f"| `{n}` | {t:.0f} | {e:.0f} | {r:.3f} |" for n, t, e, r in
              zip(names, d["autocorr_time"], d["ess"], d["rhat"])]
    lines += ["", "The emulator's error on the last round's points, predicted without them (log units; a share "
              "within two predicted standard deviations near 0.95 means its own uncertainty is honest):", "",
              "| output | RMS error | mean predicted sd | within 2 sd |", "|---|---|---|---|"]
    lines += [f"| {k} | {x['rms_log']:.3f} | {x['mean_sd_log']:.3f} | {x['within_2sd']:.2f} |" for k, x in rms]
    return "\n".join(lines) + "\n"
