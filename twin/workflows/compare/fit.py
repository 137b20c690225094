"""Fit the twin's uncertain data to a measured engine start (``hevtwin calibrate --trace``).

The residual of channel c at grid point i (recording time g_i) is

    r_ci = w_c · (y_twin,c(g_i - offset) - y_rec,c(g_i)) / (range_c · sqrt(N_c))

(range_c: the recorded channel's range in the window, N_c its valid grid points; masked points
give 0), so the cost Σ r² is Σ_c w_c² · NRMSE_c²: every channel counts by its weight, whatever
its rate. The parameters are the fitted keys in the unit cube of their declared ranges and the
time offset (in ±``offset_range_s`` about the event's, unless ``--offset`` fixes it).

1. the twin at the prior values (the scenario's) -> the common event, the window, the grid;
2. a small Latin hypercube over the keys (``starts`` points and the prior; each with its best
   offset, which needs no run); keys without any influence at the best are frozen;
3. bounded trust-region least squares (scipy.optimize.least_squares, ``trf``) from each of the
   ``refine_starts`` best start points that lie apart (the best result kept: the crank-angle
   engine's ignition has knife-edges a descent does not cross), the forward-difference
   Jacobian's runs in parallel (≤ 2 worker processes);
4. the identifiability table from the Jacobian at the fit: the linearised covariance
   s² (JᵀJ)⁻¹ (s² from the residuals, inflated for residuals that are not independent: the grid
   points per recorded sample, or the residuals' lag-one autocorrelation), a
   standard error per key; a key whose standard error exceeds ``max_se`` of its range (or that
   has no influence at all) is "not identifiable from this recording": it is dropped one at a
   time (the worst first, so one of two keys that trade off stays), put back at its prior
   value, and the rest refitted, until every fitted key is pinned.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from twin.errors import HevtwinError, ScenarioError

from .align import Aligned, align, grid_mean
from .recording import Recording, TraceError

#: how far the fit may move the offset from the event's [s]
OFFSET_RANGE_S = 0.05
#: a key whose standard error is larger than this fraction of its range is not identifiable
MAX_SE = 0.1
#: forward-difference step of the Jacobian, as a fraction of each key's range
FD_STEP = 0.02
#: a key whose Jacobian column is below this fraction of the largest has no influence
NO_INFLUENCE = 1e-6


# --- the keys ---------------------------------------------------------------------------------------
@dataclass
class FitKey:
    key: str
    lo: float
    hi: float
    prior: float
    range_from: str

    def value(self, u: float) -> float:
        return self.lo + float(np.clip(u, 0.0, 1.0)) * (self.hi - self.lo)

    def unit(self, v: float) -> float:
        return (v - self.lo) / (self.hi - self.lo)

    @property
    def scale(self) -> float:
        """What the key's standard error is measured against: its range, or twice its prior if
        that is smaller (a 3 ms lag in a 0.1-100 ms range is pinned by a fraction of 3 ms)."""
        span = self.hi - self.lo
        return min(span, 2.0 * abs(self.prior)) if self.prior else span

    def step(self, fd_step: float) -> float:
        """The Jacobian's forward-difference step in the unit cube: ``fd_step`` of the range, at
        most 5 % of the prior value."""
        return min(fd_step, max(1e-6, 0.05 * abs(self.prior) / (self.hi - self.lo))) if self.prior else fd_step


def _data_schema_range(key: str):
    """The data key's declared range from twin.data_schema (None when it declares none, or when
    that module is not there)."""
    try:
        from twin.data_schema import FIELDS
    except ImportError:
        return None
    _, comp, path = key.split(".", 2)
    f = FIELDS.get(comp, {}).get(path)
    if f is None or f.kind not in (float, int) or getattr(f, "items", 0) or f.lo is None or f.hi is None:
        return None
    return float(f.lo), float(f.hi)


def declared_range(key: str) -> tuple[float, float, str] | None:
    """(lo, hi, where declared) of a key: calibration.toml's [parameters] bounds, else the
    scenario schema's range (scenario keys) or the data schema's (data keys), else None."""
    from twin.calibrated import spec
    from twin.schema import SCHEMA
    p = spec().get("parameters", {}).get(key)
    if p and "lo" in p and "hi" in p:
        return float(p["lo"]), float(p["hi"]), "scenarios/data/calibration.toml"
    hard = hard_range(key)
    return (*hard, "twin/schema.py" if key in SCHEMA else "twin/data_schema.py") if hard else None


def hard_range(key: str) -> tuple[float, float] | None:
    """The range a key's value must lie in whatever the fit asks (the schemas'), or None."""
    from twin.schema import SCHEMA
    if key in SCHEMA:
        f = SCHEMA[key]
        if f.kind is float and f.lo is not None and f.hi is not None:
            return float(f.lo), float(f.hi)
        return None
    return _data_schema_range(key) if key.startswith("data.") else None


def default_keys() -> list[str]:
    """The parameters declared in scenarios/data/calibration.toml."""
    from twin.calibrated import spec
    return list(spec().get("parameters", {}))


def parse_fit(texts: list[str] | None, sc) -> list[FitKey]:
    """--fit KEY[,KEY...] (repeatable), each KEY or KEY=LO:HI, checked against the scenario."""
    from twin.scenario import SCHEMA, validate_key
    items = [s.strip() for t in (texts or []) for s in t.split(",") if s.strip()] or default_keys()
    if not items:
        raise ScenarioError("--fit: no keys given and none declared in scenarios/data/calibration.toml")
    out, seen = [], set()
    for item in items:
        key, _, rng = item.partition("=")
        key = key.strip()
        if key in seen:
            raise ScenarioError(f"--fit {key}: named twice")
        seen.add(key)
        if key.startswith("data."):
            validate_key(key, sc.nominal(key) if _has(sc, key) else 1.0)      # unknown path: one line
        elif key not in SCHEMA:
            validate_key(key, 0.0)                                             # names the section's keys
        elif SCHEMA[key].kind is not float:
            raise ScenarioError(f"--fit {key}: not a number key ({SCHEMA[key].kind.__name__}); only numbers are fitted")
        prior = sc.nominal(key)
        if isinstance(prior, bool) or not isinstance(prior, (int, float)) or prior is None:
            raise ScenarioError(f"--fit {key}: the scenario's value {prior!r} is not a number")
        if rng:
            try:
                lo, hi = (float(v) for v in rng.split(":"))
            except ValueError:
                raise ScenarioError(f"--fit {item}: expected KEY=LO:HI with two numbers") from None
            src = "--fit"
            hard = hard_range(key)
            if hard and (lo < hard[0] or hi > hard[1]):
                raise ScenarioError(f"--fit {key}={lo:g}:{hi:g} goes beyond the key's range [{hard[0]:g}, {hard[1]:g}]")
        else:
            d = declared_range(key)
            if d is None:
                raise ScenarioError(f"--fit {key}: no range declared for it (scenarios/data/calibration.toml, the schema); "
                                    f"give one: --fit {key}=LO:HI")
            lo, hi, src = d
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ScenarioError(f"--fit {key}: need LO < HI, got {lo:g}:{hi:g}")
        for v in (lo, hi):
            validate_key(key, v)
        if not lo <= prior <= hi:
            raise ScenarioError(f"--fit {key}: the scenario's value {prior:g} lies outside the fit range [{lo:g}, {hi:g}]")
        out.append(FitKey(key, lo, hi, float(prior), src))
    return out


def _has(sc, key: str) -> bool:
    try:
        sc.nominal(key)
        return True
    except (KeyError, TypeError):
        return False


# --- runs ---------------------------------------------------------------------------------------
def _run(job):
    """One twin run (in a worker process): the fitted signals over the time span, or an error."""
    sc, overrides, signals, t_lo, t_hi = job
    from twin import api
    try:
        res = api.run(sc.with_overrides(overrides))
    except Exception as exc:    # a failed run is a bad point, not a crash
        return {"error": f"{type(exc).__name__}: {exc}"}
    t = res.series["t_s"]
    keep = (t >= t_lo) & (t <= t_hi)
    m = res.metrics
    return {"t": t[keep], **{s: np.asarray(res.series[s])[keep] for s in signals},
            "stage_start_s": dict(res.info["stage_start_s"]), "status": m["status"],
            "metrics": {k: m.get(k) for k in ("j_max", "t_start", "t0", "tf", "t_release")}}


class Evaluator:
    """Runs of the scenario at points of the keys' unit cube, remembered, in ≤ ``workers``
    processes (1: in this process)."""

    def __init__(self, sc, keys: list[FitKey], signals: list[str], t_span: tuple[float, float],
                 workers: int = 2, log=None):
        self.sc, self.keys, self.signals = sc, keys, signals
        self.t_lo, self.t_hi = t_span
        # the run lasts to the end of the window, whatever the fitted keys do to the ignition
        self.run_overrides = {"simulation.end_time_s": max(0.011, min(100.0, self.t_hi + 0.02)),
                              "simulation.after_ignition_s": 100.0}
        self.workers = max(1, int(workers))
        self.log = log or (lambda s: None)
        self.memo: dict[tuple, dict] = {}
        self.runs = 0
        self._pool = None

    def __enter__(self):
        if self.workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))
        return self

    def __exit__(self, *exc):
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def values(self, u) -> dict[str, float]:
        return {k.key: k.value(x) for k, x in zip(self.keys, u)}

    def overrides(self, u) -> dict:
        return {**self.values(u), **self.run_overrides}

    def many(self, us, progress: str | None = None) -> list[dict]:
        keys = [tuple(np.round(np.asarray(u, float), 12)) for u in us]
        todo = list(dict.fromkeys(k for k in keys if k not in self.memo))
        if todo:
            jobs = [(self.sc, self.overrides(np.array(k)), self.signals, self.t_lo, self.t_hi) for k in todo]
            bar = None
            if progress and len(jobs) >= 4:
                from twin.workflows.runs.progress import Progress
                bar = Progress(len(jobs), label=progress)
            results = []
            it = self._pool.map(_run, jobs) if self._pool is not None else map(_run, jobs)
            for r in it:
                results.append(r)
                if bar:
                    bar.update(failed="error" in r)
            for k, r in zip(todo, results):
                self.memo[k] = r
            self.runs += len(jobs)
        return [self.memo[k] for k in keys]

    def one(self, u) -> dict:
        return self.many([u])[0]


# --- residuals ------------------------------------------------------------------------------------
class Residuals:
    """The weighted, normalised residuals of the aligned recording against a run."""

    def __init__(self, al: Aligned):
        self.al = al
        self.signals = list(al.channels)
        self.n = {s: int(al.channels[s].valid.sum()) for s in self.signals}
        self.k = {s: al.weights[s] / (al.scales[s] * math.sqrt(self.n[s])) for s in self.signals}

    def twin_on_grid(self, out: dict, offset: float, s: str) -> np.ndarray:
        """The twin's signal at the grid points; given the moving mean over one grid step that
        a faster recorded channel was given (align.resample), so both are filtered alike."""
        x = out[s]
        if self.al.channels[s].smoothed and len(out["t"]) > 2:
            dg = float(self.al.grid[1] - self.al.grid[0])
            x = grid_mean(x, float(np.median(np.diff(out["t"]))), dg)
        return np.interp(self.al.grid - offset, out["t"], x)

    def __call__(self, out: dict, offset: float) -> np.ndarray:
        parts = []
        for s in self.signals:
            g = self.al.channels[s]
            if "error" in out or len(out.get("t", ())) < 2:
                r = np.where(g.valid, self.k[s] * self.al.scales[s], 0.0)       # a failed run: 100 % error
            else:
                r = np.where(g.valid, self.k[s] * (self.twin_on_grid(out, offset, s) - g.y), 0.0)
            parts.append(r)
        return np.concatenate(parts)

    def nrmse(self, out: dict, offset: float) -> dict[str, float]:
        """Per channel: RMS error over its valid grid points / its recorded range."""
        res = {}
        for s in self.signals:
            g = self.al.channels[s]
            if "error" in out:
                res[s] = math.nan
                continue
            e = (self.twin_on_grid(out, offset, s) - g.y)[g.valid]
            res[s] = float(np.sqrt(np.mean(e ** 2)) / self.al.scales[s])
        return res

    def inflation(self, r: np.ndarray | None = None) -> float:
        """How many grid residuals count as one independent one (≥ 1), over the fitted channels
        weighted by their share of the cost: the grid points per recorded sample (a channel
        slower than the grid is interpolated), or, if larger, (1 + ρ)/(1 - ρ) of the residuals'
        lag-one autocorrelation ρ at the fit (misfit that is not white noise)."""
        m = len(self.al.grid)
        num = den = 0.0
        for i, s in enumerate(self.signals):
            f = self.n[s] / max(1, min(self.n[s], self.al.channels[s].samples_in_window))
            w = 1.0
            if r is not None:
                rc = r[i * m:(i + 1) * m][self.al.channels[s].valid]
                w = float(np.sum(rc ** 2))
                if len(rc) > 2 and np.any(rc):
                    rho = float(np.clip(np.corrcoef(rc[:-1], rc[1:])[0, 1], 0.0, 0.96))
                    f = max(f, (1 + rho) / (1 - rho))
            num += w * f
            den += w
        return max(1.0, num / den) if den > 0 else 1.0


def best_offset(res: Residuals, out: dict, lo: float, hi: float) -> float:
    """The offset in [lo, hi] that minimises the cost of one run (no new run needed)."""
    from scipy.optimize import minimize_scalar
    if "error" in out:
        return 0.5 * (lo + hi)
    cost = lambda o: float(np.sum(res(out, o) ** 2))
    # a coarse scan first (the cost of a shift need not be convex over ±50 ms), then Brent
    grid = np.linspace(lo, hi, 41)
    k = int(np.argmin([cost(o) for o in grid]))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    if b <= a:
        return float(grid[k])
    r = minimize_scalar(cost, bounds=(a, b), method="bounded", options={"xatol": 1e-5})
    return float(r.x) if r.fun <= cost(grid[k]) else float(grid[k])


# --- identifiability ------------------------------------------------------------------------------
@dataclass
class KeyStatus:
    key: str
    prior: float
    value: float
    lo: float
    hi: float
    range_from: str
    std_error: float             # in the key's unit (inf: no influence)
    rel_std_error: float         # of its range
    sensitivity: float           # Jacobian column norm (per unit of range)
    identifiable: bool
    why: str = ""

    @property
    def status(self) -> str:
        return "fitted" if self.identifiable else "not identifiable from this recording"


def identifiability(J: np.ndarray, r: np.ndarray, m_valid: int, inflation: float, n_keys: int,
                    max_se: float = MAX_SE, factor: np.ndarray | None = None
                    ) -> tuple[list[bool], np.ndarray, list[str], np.ndarray]:
    """Which of the first ``n_keys`` Jacobian columns the recording pins (the rest, the offset,
    always counts): (identifiable per key, standard errors in unit-range terms, why not, the
    singular values of the identifiable columns). Keys are dropped one at a time, the one with
    the largest standard error first, until every remaining one is within ``max_se`` (of its
    range, times ``factor``: range / FitKey.scale)."""
    factor = np.ones(n_keys) if factor is None else np.asarray(factor, float)
    p_all = J.shape[1]
    norms = np.linalg.norm(J, axis=0)
    top = float(np.max(norms[:n_keys])) if n_keys else 0.0
    keep = list(range(p_all))
    why = [""] * n_keys
    se = np.full(n_keys, math.inf)
    for i in range(n_keys):
        if norms[i] <= NO_INFLUENCE * max(top, 1e-300) or norms[i] == 0.0:
            keep.remove(i)
            why[i] = "no influence on the mapped channels"
    dof = max(1, m_valid - len(keep))
    s2 = float(np.sum(r ** 2)) / dof * inflation

    def errors(cols):
        Jk = J[:, cols]
        cov = s2 * np.linalg.pinv(Jk.T @ Jk)
        return np.sqrt(np.maximum(np.diag(cov), 0.0)), cov

    while True:
        cols = keep
        e, cov = errors(cols)
        keys_in = [(j, c) for j, c in enumerate(cols) if c < n_keys]
        for j, c in keys_in:
            se[c] = e[j]
        bad = [(e[j] * factor[c], j, c) for j, c in keys_in if not e[j] * factor[c] <= max_se]
        if not bad:
            break
        _, j, c = max(bad)
        d = np.sqrt(np.diag(cov))
        corr = [(abs(cov[j, k] / (d[j] * d[k])) if d[j] > 0 and d[k] > 0 else 0.0, kc)
                for k, kc in enumerate(cols) if kc != c]
        partner = max(corr) if corr else (0.0, None)
        why[c] = f"standard error {100 * e[j] * factor[c]:.0f} % of its " + ("range" if factor[c] == 1 else "prior x 2")
        if partner[1] is not None and partner[0] > 0.9:
            why[c] += f"; trades off against {'the time offset' if partner[1] >= n_keys else '#' + str(partner[1])} " \
                      f"(correlation {partner[0]:.2f})"
        keep.remove(c)
    ident = [i in keep for i in range(n_keys)]
    sv = np.linalg.svd(J[:, [c for c in keep if c < n_keys]], compute_uv=False) if any(ident) else np.array([])
    return ident, se, why, sv


# --- the fit --------------------------------------------------------------------------------------
@dataclass
class FitResult:
    keys: list[FitKey]
    table: list[KeyStatus]
    values: dict[str, float]               # every key: fitted, or its prior when not identifiable
    offset_prior: float
    offset: float
    offset_fitted: bool
    aligned: Aligned
    before: dict                           # run outputs at the prior values
    after: dict                            # at the fit
    nrmse_before: dict
    nrmse_after: dict
    cost_before: float
    cost_after: float
    singular_values: list[float]
    runs: int
    wall_s: float
    optimizer: str
    sc: object = None
    notes: list[str] = field(default_factory=list)
    offset_before: float = 0.0             # the best offset of the run at the prior values

    @property
    def fitted(self) -> dict[str, float]:
        return {k.key: k.value for k in self.table if k.identifiable}

    @property
    def not_identifiable(self) -> list[str]:
        return [k.key for k in self.table if not k.identifiable]


def prior_run(sc, signals: list[str]) -> tuple[dict, dict]:
    """The twin at the scenario's own values: (outputs over the whole run, its metrics)."""
    from twin import api
    from twin.errors import SimulationError
    try:
        res = api.run(sc)
    except SimulationError as exc:
        raise SimulationError(f"the twin at the scenario's values failed: {exc}") from None
    out = {"t": res.series["t_s"], **{s: np.asarray(res.series[s]) for s in set(signals) | {"w_engine_rad_s"}}}
    return out, {**res.metrics, "stage_start_s": dict(res.info["stage_start_s"])}


def fit_trace(rec: Recording, sc, keys: list[FitKey], *, offset: float | None = None,
              window: tuple[float, float] | None = None, starts: int = 8, maxfev: int = 30, workers: int = 2,
              refine_starts: int = 3,
              max_se: float = MAX_SE, fd_step: float = FD_STEP, offset_range_s: float = OFFSET_RANGE_S,
              max_gap_s: float | None = None, seed: int = 37, log=None) -> FitResult:
    """Fit ``keys`` of ``sc`` to the recording (module docstring)."""
    from scipy.optimize import least_squares
    from scipy.stats import qmc
    from .align import MAX_GAP_S
    log = log or (lambda s: None)
    t_start_wall = time.perf_counter()
    signals = rec.fitted
    if not signals:
        raise TraceError(f"{rec.path}: no channel to fit (all weights 0, or only the stage)")
    out0, m0 = prior_run(sc, signals)
    al = align(rec, out0["t"], out0, m0["stage_start_s"], m0["tf"], sc["metrics.window_after_ignition_s"],
               offset=offset, window=window, max_gap_s=MAX_GAP_S if max_gap_s is None else max_gap_s)
    # nothing is printed before the recording has passed every check (a refusal is one line)
    log(f"fitting {len(keys)} keys to {rec.path} ({rec.format.upper()}, {len(rec.channels)} channels"
        + (", SYNTHETIC" if "synthetic" in rec.comment.lower() else "") + f") with {sc.label()}; "
        f"{max(1, int(workers))} worker(s)")
    for n in list(rec.notes) + al.notes:
        log(f"  {n}")
    res = Residuals(al)
    fit_offset = offset is None
    o_lo, o_hi = (al.offset0 - offset_range_s, al.offset0 + offset_range_s) if fit_offset else (offset, offset)
    span = (al.window_twin[0] - offset_range_s - 0.01, al.window_twin[1] + offset_range_s + 0.01)
    if al.event:
        log(f"aligned on the {al.event.name}: recording {al.event.t_recording:.4f} s = twin {al.event.t_twin:.4f} s "
            f"(offset {al.offset0:+.4f} s{', fitted within ±%g ms' % (1e3 * offset_range_s) if fit_offset else ''})")
    log(f"window {al.grid[0]:.3f}-{al.grid[-1]:.3f} s (recording time), {len(al.grid)} grid points of "
        f"{1e3 * (al.grid[1] - al.grid[0]):.0f} ms; channels {', '.join(res.signals)}")
    n = len(keys)
    u_prior = np.array([k.unit(k.prior) for k in keys])
    z = lambda o: (o - o_lo) / (o_hi - o_lo) if fit_offset else 0.0
    o_of = lambda zz: o_lo + float(np.clip(zz, 0, 1)) * (o_hi - o_lo) if fit_offset else o_lo
    m_valid = sum(res.n.values())
    with Evaluator(sc, keys, res.signals, span, workers, log) as ev:
        before = ev.one(u_prior)
        if "error" in before:
            raise HevtwinError(f"the twin at the scenario's values failed: {before['error']}")
        off_before = best_offset(res, before, o_lo, o_hi) if fit_offset else o_lo
        r_before = res(before, off_before)
        cost_before = float(np.sum(r_before ** 2))
        log(f"before the fit: cost {cost_before:.4g}; " + ", ".join(f"{s} {100 * v:.1f} %" for s, v in
                                                                    res.nrmse(before, off_before).items()))
        # 2. global start
        pts = [u_prior]
        if starts > 0 and n:
            pts += list(qmc.LatinHypercube(d=n, seed=seed).random(starts))
        outs = ev.many(pts, progress="start points")
        scored = []
        for u, o in zip(pts, outs):
            oo = best_offset(res, o, o_lo, o_hi) if fit_offset else o_lo
            scored.append((float(np.sum(res(o, oo) ** 2)), np.asarray(u, float), oo))
        scored.sort(key=lambda x: x[0])
        log(f"best of {len(pts)} start points: cost {scored[0][0]:.4g}")

        def jacobian(u, off, cols):
            """Columns ``cols`` (key indices) and the offset's of the residual Jacobian at (u, off)."""
            base = ev.one(u)
            r0 = res(base, off)
            pts, hs = [], []
            for i in cols:
                h = keys[i].step(fd_step)
                h = h if u[i] + h <= 1.0 else -h
                e = u.copy()
                e[i] += h
                pts.append(e)
                hs.append(h)
            rs = ev.many(pts, progress="Jacobian runs")
            J = [(res(o, off) - r0) / h for o, h in zip(rs, hs)]
            if fit_offset:
                dh = 2e-4
                J.append((res(base, off + dh) - res(base, off - dh)) / (2 * dh / (o_hi - o_lo)))
            return np.column_stack(J) if J else np.zeros((len(r0), 0)), r0

        def refine(u_start, off_start, active):
            """Trust-region least squares over the active keys (and the offset) from one point:
            (u, offset, cost, scipy's message)."""
            u_base = u_start.copy()
            if not (active or fit_offset):
                return u_base, off_start, float(np.sum(res(ev.one(u_base), off_start) ** 2)), "nothing to fit"
            x0 = np.clip(np.concatenate([u_base[active], [z(off_start)] if fit_offset else []]), 1e-9, 1 - 1e-9)
            step = [0]

            def split(x):
                u = u_base.copy()
                u[active] = x[:len(active)]
                return u, (o_of(x[len(active)]) if fit_offset else o_lo)

            def fun(x):
                u, off = split(x)
                r = res(ev.one(u), off)
                step[0] += 1
                log(f"  step {step[0]:2d}: cost {float(np.sum(r ** 2)):.6g}  "
                    + ", ".join(f"{keys[i].key.rsplit('.', 1)[-1]} {keys[i].value(u[i]):.5g}" for i in active)
                    + (f", offset {off:+.4f} s" if fit_offset else ""))
                return r

            def jac(x):
                u, off = split(x)
                return jacobian(u, off, active)[0]

            sol = least_squares(fun, x0, jac=jac, bounds=(0.0, 1.0), method="trf", max_nfev=maxfev,
                                xtol=1e-5, ftol=1e-6, gtol=1e-8, x_scale=1.0)
            u, off = split(sol.x)
            return u, off, float(np.sum(sol.fun ** 2)), str(sol.message)

        # keys without any influence at the best start are frozen at their prior values
        u_cur, off_cur = scored[0][1].copy(), scored[0][2]
        J0, r0 = jacobian(u_cur, off_cur, list(range(n)))
        norms = np.linalg.norm(J0[:, :n], axis=0) if n else np.array([])
        top = float(norms.max()) if n else 0.0
        active = [i for i in range(n) if norms[i] > NO_INFLUENCE * max(top, 1e-300)]
        for i in range(n):
            if i not in active:
                log(f"  {keys[i].key}: no influence on the mapped channels; left at {keys[i].prior:g}")
        # the refinement from the best `refine` start points, each at least 0.15 apart (in the
        # unit cube of the active keys) from those taken: a start's cost may hide a cliff
        # (a knife-edge of the ignition on the crank ripple, a damper stick-slip switch) between it
        # and the optimum, which a least-squares descent does not cross
        chosen = []
        for c, u, oo in scored:
            ua = u[active]
            if all(np.max(np.abs(ua - v[1][active])) >= 0.15 for v in chosen) or not chosen:
                chosen.append((c, u, oo))
            if len(chosen) >= max(1, refine_starts):
                break
        message, table_info, best = "", None, None
        for k, (c, u, oo) in enumerate(chosen):
            u0 = u.copy()
            u0[[i for i in range(n) if i not in active]] = u_prior[[i for i in range(n) if i not in active]]
            if len(chosen) > 1:
                log(f"least squares from start point {k + 1} of {len(chosen)} (cost {c:.4g})")
            got = refine(u0, oo, active)
            if best is None or got[2] < best[2]:
                best = got
        u_cur, off_cur, _, message = best
        for rnd in range(4):
            if rnd:
                u_cur, off_cur, _, message = refine(u_cur, off_cur, active)
            # identifiability at the fit, over every key
            J, r = jacobian(u_cur, off_cur, list(range(n)))
            ident, se, why, sv = identifiability(J, r, m_valid, res.inflation(r), n, max_se,
                                             np.array([(k.hi - k.lo) / k.scale for k in keys]))
            table_info = (ident, se, why, sv, J)
            want = [i for i in range(n) if ident[i]]
            if want == active:
                break
            for i in range(n):
                if i in active and not ident[i]:
                    log(f"  {keys[i].key}: {why[i]} -> not identifiable from this recording; back to {keys[i].prior:g}")
                if i not in want:
                    u_cur[i] = u_prior[i]
            active = want
            log(f"refit with {', '.join(keys[i].key for i in active) or 'the offset only'}")
        after = ev.one(u_cur)
        ident, se, why, sv, J = table_info
        runs = ev.runs
    names = {f"#{i}": keys[i].key for i in range(n)}
    table = []
    for i, k in enumerate(keys):
        w = why[i]
        for tag, name in names.items():
            w = w.replace(tag, name)
        table.append(KeyStatus(k.key, k.prior, k.value(u_cur[i]) if ident[i] else k.prior, k.lo, k.hi, k.range_from,
                               float(se[i] * (k.hi - k.lo)), float(se[i]), float(np.linalg.norm(J[:, i])),
                               bool(ident[i]), w))
    r_after = res(after, off_cur)
    return FitResult(keys, table, {t.key: t.value for t in table}, al.offset0, off_cur, fit_offset, al, before, after,
                     res.nrmse(before, off_before), res.nrmse(after, off_cur), cost_before,
                     float(np.sum(r_after ** 2)), [float(x) for x in sv], runs, time.perf_counter() - t_start_wall,
                     f"Latin hypercube ({starts} points + the prior) + trust-region least squares (scipy, trf) "
                     f"from the best {len(chosen)}: {message}",
                     sc, list(rec.notes) + list(al.notes), off_before)
