"""Recording and twin on one clock and one grid: the start event, the window, resampling, gaps,
and the start metrics measured from a recording by the twin's own definitions.

Time: ``t_recording = t_twin + offset``. The offset comes from a common event, found in both by
the same rule: the B1 release (the first sample of stage >= 2) when the stage is recorded, else
the first rise of the engine speed (the first time it passes 10 % of its rise and stays there
for 10 ms). A fit refines it (or ``--offset`` fixes it).

Resampling: each channel onto one uniform grid in recording time, by the mean of its samples in
each grid cell when it is faster than the grid, by linear interpolation when slower. A gap (no
valid sample, NaN or a missing time span) up to ``max_gap_s`` (or 2.5 of the channel's own
sample steps, if longer) is interpolated; a longer one is masked from the residuals.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .recording import STAGE, Channel, Recording, TraceError

#: gaps up to this long are interpolated, longer ones masked [s]
MAX_GAP_S = 0.02
#: the window starts this long before the B1 release [s]
PRE_RELEASE_S = 0.05
#: the fewest valid samples a fitted channel needs in the window
MIN_SAMPLES = 20
#: the residual grid's step [s]
GRID_STEP_S = 0.002
#: the rise the start event is detected at: this fraction of the engine speed's rise
RISE_FRACTION = 0.1
RISE_HOLD_S = 0.01


# --- events ---------------------------------------------------------------------------------------
def first_rise(t: np.ndarray, x: np.ndarray, fraction: float = RISE_FRACTION, hold_s: float = RISE_HOLD_S) -> float | None:
    """The first time ``x`` passes ``fraction`` of its rise above its initial level and stays
    above for ``hold_s`` (linear between the samples), or None. Initial level: the median of the
    first 2 % of the valid samples (at least 5); the rise: to the 99th percentile."""
    ok = np.isfinite(x)
    t, x = np.asarray(t)[ok], np.asarray(x)[ok]
    if len(t) < 10:
        return None
    n0 = max(5, len(x) // 50)
    x0 = float(np.median(x[:n0]))
    amp = float(np.percentile(x, 99)) - x0
    if not amp > 0:
        return None
    thr = x0 + fraction * amp
    above = x > thr
    step = float(np.median(np.diff(t)))
    m = max(3, int(round(hold_s / step)) if step > 0 else 3)
    # first index k with above[k : k+m] all true (a running count of the samples above)
    run = np.convolve(above.astype(int), np.ones(m, dtype=int), mode="valid")
    hits = np.flatnonzero(run == m)
    if not len(hits):
        return None
    k = int(hits[0])
    if k == 0:
        return float(t[0])
    x1, x2 = x[k - 1], x[k]
    return float(t[k - 1] + (thr - x1) / (x2 - x1) * (t[k] - t[k - 1])) if x2 != x1 else float(t[k])


def first_at_least(t: np.ndarray, x: np.ndarray, level: float, after: float = -math.inf) -> float | None:
    ok = np.isfinite(x) & (t >= after)
    k = np.flatnonzero(ok & (x >= level - 1e-9))
    return float(t[k[0]]) if len(k) else None


def first_at_most(t: np.ndarray, x: np.ndarray, level: float, after: float = -math.inf) -> float | None:
    ok = np.isfinite(x) & (t >= after)
    k = np.flatnonzero(ok & (x <= level))
    return float(t[k[0]]) if len(k) else None


@dataclass
class Event:
    name: str            # "B1 release" or "engine speed rise"
    t_recording: float
    t_twin: float

    @property
    def offset(self) -> float:
        return self.t_recording - self.t_twin


def common_event(rec: Recording, twin_t: np.ndarray, twin_series: dict, twin_stage_start: dict) -> Event:
    """The event that puts recording and twin on one clock (module docstring)."""
    if STAGE in rec.channels:
        c = rec.channels[STAGE]
        t_rec = first_at_least(c.t, c.x, 2.0)
        t_tw = twin_stage_start.get(2)
        if t_rec is not None and t_tw is not None:
            return Event("B1 release (stage 2)", t_rec, float(t_tw))
    if "w_engine_rad_s" in rec.channels:
        c = rec.channels["w_engine_rad_s"]
        t_rec = first_rise(c.t, c.x)
        t_tw = first_rise(twin_t, twin_series["w_engine_rad_s"])
        if t_rec is None:
            raise TraceError(f"{rec.path}: channel {c.source!r} (w_engine_rad_s): the engine speed never rises; "
                             "no engine start to align on (give --offset SECONDS)")
        if t_tw is None:
            raise TraceError("the twin's engine never turns in this scenario: nothing to align the recording on")
        return Event("engine speed rise", t_rec, t_tw)
    raise TraceError(f"{rec.path}: cannot find the start in the recording: map the engine speed (w_engine_rad_s) "
                     "or the stage, or give --offset SECONDS")


# --- resampling -----------------------------------------------------------------------------------
@dataclass
class OnGrid:
    """A channel on the common grid: values, validity, and what was done about its gaps."""
    y: np.ndarray
    valid: np.ndarray
    samples_in_window: int
    gaps: list = field(default_factory=list)    # (start, end, "interpolated" | "masked")
    smoothed: bool = False                      # faster than the grid: given its moving mean


def grid_mean(x: np.ndarray, step: float, dg: float) -> np.ndarray:
    """A centred moving mean of samples ``step`` apart over one grid step ``dg`` (an odd number
    of samples, fewer and still centred at the ends)."""
    k = max(1, int(round(dg / step)))
    k += 1 - k % 2
    if k == 1:
        return np.asarray(x, float)
    cs = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(len(x))
    half = np.minimum(np.minimum(i, len(x) - 1 - i), k // 2)
    return (cs[i + half + 1] - cs[i - half]) / (2 * half + 1)


def resample(ch: Channel, grid: np.ndarray, max_gap_s: float = MAX_GAP_S) -> OnGrid:
    """``ch`` on ``grid`` (uniform, recording time): cell means when the channel is faster, linear
    interpolation when slower; short gaps interpolated, long gaps and the grid beyond the
    channel's span masked."""
    ok = np.isfinite(ch.x)
    t, x = ch.t[ok], ch.x[ok]
    n_in = int(np.count_nonzero((t >= grid[0]) & (t <= grid[-1]))) if len(t) else 0
    if len(t) < 2:
        return OnGrid(np.zeros_like(grid), np.zeros(len(grid), bool), n_in)
    dg = float(grid[1] - grid[0]) if len(grid) > 1 else 1.0
    step = float(np.median(np.diff(t)))
    smoothed = step < 0.5 * dg
    if smoothed:
        # faster than the grid: a centred moving mean over one grid step first (no time shift,
        # the noise averaged down), then interpolated; the twin is given the same mean
        x = grid_mean(x, step, dg)
    y = np.interp(grid, t, x)
    valid = (grid >= t[0] - 0.5 * step) & (grid <= t[-1] + 0.5 * step)
    thr = max(max_gap_s, 2.5 * step)
    gaps = []
    # spans without a valid sample: between consecutive valid samples, and NaN runs in between
    dt = np.diff(t)
    for k in np.flatnonzero(dt > 1.5 * step):
        a, b = float(t[k]), float(t[k + 1])
        if b < grid[0] or a > grid[-1]:
            continue
        if b - a > thr:
            valid &= ~((grid > a) & (grid < b))
            gaps.append((a, b, "masked"))
        else:
            gaps.append((a, b, "interpolated"))
    return OnGrid(y, valid, n_in, gaps, smoothed)


@dataclass
class Aligned:
    """The recording on the common grid over the window."""
    grid: np.ndarray                        # recording time [s]
    offset0: float                          # the event's offset (t_recording - t_twin) [s]
    event: Event | None
    window_twin: tuple[float, float]        # the window in twin time at offset0 [s]
    channels: dict[str, OnGrid]             # fitted signals
    scales: dict[str, float]                # each channel's normalisation (its range in the window)
    weights: dict[str, float]
    notes: list[str] = field(default_factory=list)

    def twin_time(self, offset: float) -> np.ndarray:
        return self.grid - offset


def channel_scale(y: np.ndarray, valid: np.ndarray) -> float:
    """A channel's range in the window, robust to spikes: its 99.5th less its 0.5th percentile."""
    v = y[valid]
    return float(np.percentile(v, 99.5) - np.percentile(v, 0.5)) if len(v) else 0.0


def noise_level(ch: Channel) -> float:
    """The channel's sample-to-sample noise (std of the first differences / sqrt 2)."""
    x = ch.x[np.isfinite(ch.x)]
    return float(np.std(np.diff(x)) / math.sqrt(2.0)) if len(x) > 2 else 0.0


def align(rec: Recording, twin_t, twin_series, twin_stage_start, tf_twin: float | None, window_after_s: float,
          offset: float | None = None, window: tuple[float, float] | None = None, max_gap_s: float = MAX_GAP_S,
          grid_step_s: float = GRID_STEP_S, signals: list[str] | None = None) -> Aligned:
    """The recording on the common grid over the start window (module docstring).

    ``offset``: given (no event search); ``window``: (start, end) in recording time instead of
    [B1 release - 50 ms, ignition + metrics.window_after_ignition_s] of the twin's run."""
    event = None
    if offset is None:
        event = common_event(rec, twin_t, twin_series, twin_stage_start)
        offset = event.offset
    r0, r1 = rec.span_s
    if window is not None:
        lo, hi = window[0] - offset, window[1] - offset
        if not hi > lo:
            raise TraceError(f"--window {window[0]:g}:{window[1]:g}: the end must come after the start")
    else:
        t_rel = twin_stage_start.get(2, float(twin_t[0]))
        lo = t_rel - PRE_RELEASE_S
        hi = (tf_twin + window_after_s) if tf_twin is not None else float(twin_t[-1])
    lo = max(lo, r0 - offset, float(twin_t[0]))
    hi = min(hi, r1 - offset)
    if not hi - lo > 10 * grid_step_s:
        raise TraceError(f"{rec.path}: the recording ({r0:.3f}-{r1:.3f} s) and the twin's start window do not overlap "
                         f"at the offset {offset:+.4f} s (recording - twin time)")
    n = int(math.floor((hi - lo) / grid_step_s)) + 1
    grid = lo + offset + grid_step_s * np.arange(n)
    chans, scales, weights, notes = {}, {}, {}, []
    for s in (signals if signals is not None else rec.fitted):
        c = rec.channels[s]
        g = resample(c, grid, max_gap_s)
        where = f"{rec.path}: channel {c.source!r} ({s})"
        if g.samples_in_window < MIN_SAMPLES:
            raise TraceError(f"{where}: only {g.samples_in_window} samples in the start window "
                             f"{grid[0]:.3f}-{grid[-1]:.3f} s (recording time); need {MIN_SAMPLES}")
        if g.valid.sum() < MIN_SAMPLES:
            raise TraceError(f"{where}: the window {grid[0]:.3f}-{grid[-1]:.3f} s is almost all gap "
                             f"({int(g.valid.sum())} valid grid points)")
        for a, b, what in g.gaps:
            notes.append(f"{s}: gap {a:.3f}-{b:.3f} s ({1e3 * (b - a):.0f} ms) {what}")
        sc = channel_scale(g.y, g.valid)
        noise = noise_level(c)
        if not sc > 3.0 * noise or sc <= 1e-12 * max(1.0, float(np.max(np.abs(g.y[g.valid])))):
            notes.append(f"{s}: flat in the window (range {sc:.3g} against noise {noise:.3g} {c.unit}): not fitted")
            continue
        chans[s], scales[s], weights[s] = g, sc, c.weight
    if not chans:
        raise TraceError(f"{rec.path}: no recorded channel changes in the start window; nothing to compare")
    return Aligned(grid, offset, event, (float(grid[0] - offset), float(grid[-1] - offset)), chans, scales,
                   weights, notes)


# --- the start metrics of a recording -------------------------------------------------------------
def _uniform(ch: Channel, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The channel on a uniform grid of its own median step over [lo, hi] (gaps interpolated)."""
    ok = np.isfinite(ch.x)
    t, x = ch.t[ok], ch.x[ok]
    step = float(np.median(np.diff(t)))
    n = max(2, int(math.floor((hi - lo) / step)) + 1)
    g = lo + step * np.arange(n)
    return g, np.interp(g, t, x)


def recorded_metrics(rec: Recording, sc, offset: float, twin_stage_start: dict) -> dict:
    """j_max and t_start measured from the recording, by twin.metrics' definitions (the jerk of
    the vehicle acceleration, Butterworth-filtered at metrics.jerk_filter_Hz, over the B1 release
    to metrics.window_after_ignition_s after ignition; t_start = ignition - B1 open).

    The stages' times: the stage channel when recorded; else B1 open where the B1 pressure falls
    to the brake's open pressure, ignition where the engine speed, low-passed as the ECU does
    (control.speed_filter_s at control.sample_time_s), reaches the scenario's ignition speed;
    what is neither recorded nor derivable comes from the twin's run through the alignment (said
    in ``how``)."""
    from bodies.engine_friction import ignition_speed_rad_s
    from twin import metrics
    how, st = {}, {}
    stage = rec.channels.get(STAGE)
    for s, name in ((2, "release"), (3, "t0"), (4, "tf")):
        if stage is not None:
            v = first_at_least(stage.t, stage.x, float(s))
            if v is not None:
                st[s], how[name] = v, "stage channel"
    if 3 not in st and "p_b1_Pa" in rec.channels:
        c = rec.channels["p_b1_Pa"]
        p_open = sc.component("brake")["return_spring_pressure_Pa"]
        v = first_at_most(c.t, c.x, p_open, after=st.get(2, twin_stage_start.get(2, -math.inf) + offset))
        if v is not None:
            st[3], how["t0"] = v, f"B1 pressure at its open pressure ({p_open / 1e5:g} bar)"
    for s, name in ((2, "release"), (3, "t0")):
        if s not in st and twin_stage_start.get(s) is not None:
            st[s], how[name] = twin_stage_start[s] + offset, "the twin's, through the alignment"
    if 4 not in st and "w_engine_rad_s" in rec.channels and 3 in st:
        c = rec.channels["w_engine_rad_s"]
        ts = sc["control.sample_time_s"]
        ok = np.isfinite(c.x)
        t_ecu = np.arange(c.t[ok][0], c.t[ok][-1], ts)
        w = np.interp(t_ecu, c.t[ok], c.x[ok])
        k = ts / (sc["control.speed_filter_s"] + ts)
        wf = np.empty_like(w)
        acc = w[0]
        for i, v in enumerate(w):
            acc += k * (v - acc)
            wf[i] = acc
        ign = ignition_speed_rad_s(sc["engine.coolant_temp_C"], sc.component("engine"))
        v = first_at_least(t_ecu, wf, ign, after=st[3])
        if v is not None:
            st[4], how["tf"] = v, f"engine speed (ECU-filtered) at the ignition speed {ign * 60 / (2 * math.pi):.0f} rpm"
    out = {"t_release": st.get(2), "t0": st.get(3), "tf": st.get(4), "how": how,
           "t_start": (st[4] - st[3]) if 4 in st and 3 in st else None, "j_max": None}
    cutoff, after = sc["metrics.jerk_filter_Hz"], sc["metrics.window_after_ignition_s"]
    if 2 in st:
        lo = st[2] - 0.2
        hi = (st[4] + after + 0.2) if 4 in st else rec.span_s[1]
        a = None
        if "a_vehicle_m_s2" in rec.channels:
            t, a = _uniform(rec.channels["a_vehicle_m_s2"], max(lo, rec.channels["a_vehicle_m_s2"].t[0]),
                            min(hi, rec.channels["a_vehicle_m_s2"].t[-1]))
            how["j_max"] = "vehicle acceleration"
        elif "v_vehicle_m_s" in rec.channels:
            t, v = _uniform(rec.channels["v_vehicle_m_s"], max(lo, rec.channels["v_vehicle_m_s"].t[0]),
                            min(hi, rec.channels["v_vehicle_m_s"].t[-1]))
            a = np.gradient(v, t)
            how["j_max"] = "vehicle speed, differentiated (noisier than a recorded acceleration)"
        if a is not None and len(t) > 20:
            m, _ = metrics.start_metrics(t, a, st, cutoff, after)
            out["j_max"] = m["j_max"]
            out["jerk_window_s"] = m["jerk_window_s"]
    return out
