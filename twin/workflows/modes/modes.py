"""The driveline's modes along an engine start, and which of them the crank's firing orders cross.

Linearised at frozen states with the independent numpy model (twin/linear.py: the rotors' inertias,
the mesh, shaft and TI-shaft springs, the damper and B1 as linear springs):

    EV drive            B1 locked (its bristle spring to ground), damper washers stuck
    after the release   B1 open, washers stuck
    cranking, stage 1   B1 open, washers slipping, damper at its first-stage rate k1
    cranking, stage 2   B1 open, washers slipping, damper at its second-stage rate k2

For each: the damped modes below ``F_MAX_HZ`` from the state-space eigenvalues of
M·q'' + C·q' + K·q = 0 (frequency |λ|/2π, damping ratio −Re λ/|λ|; the rigid drive mode and the
kHz mesh modes left out) and the mode shapes as each rotor's share of the mode's kinetic energy.

Campbell diagram: the cranking modes against the crank speed from rest to the firing speed with
the four-cylinder engine's excitation orders (2nd: one compression per half revolution, 4th);
each crossing speed n = 60·f/k, and from a run of the scenario, when its crank's mean speed (the
speed low-passed at 2 Hz, below the compression pulses that make the instantaneous speed swing)
passes that speed and how long it stays within ±10 % of it (the resonance a slow crank dwells in).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from bodies.layout import DOFS, INDEX
from twin import linear, parameters

F_MAX_HZ = 200.0
ORDERS = (2, 4)
DWELL_BAND = 0.10
MEAN_SPEED_HZ = 2.0          # the crank's mean speed: its speed low-passed below the compression pulses
RPM = 60.0 / (2.0 * math.pi)
STATES = (
    ("EV drive (B1 locked)", {"carrier_locked": True, "tds_stuck": True}),
    ("after the B1 release (washers stuck)", {"carrier_locked": False, "tds_stuck": True}),
    ("cranking, damper stage 1", {"carrier_locked": False, "tds_stuck": False, "tds_stage": 1}),
    ("cranking, damper stage 2", {"carrier_locked": False, "tds_stuck": False, "tds_stage": 2}),
)
CRANKING = STATES[2:]


@dataclass
class Mode:
    f_Hz: float
    zeta: float
    share: dict          # rotor -> share of the mode's kinetic energy (sums to 1)


def modes(p, carrier_locked: bool, tds_stuck: bool, tds_stage: int = 1, f_max_Hz: float = F_MAX_HZ) -> list[Mode]:
    """The damped modes below f_max of the plant parameters ``p`` in one frozen state."""
    M, C, K = linear.matrices(p, carrier_locked, tds_stuck, tds_stage)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    lam, vec = sla.eig(A)
    out = []
    for k in np.argsort(np.abs(lam)):
        lk = lam[k]
        w = abs(lk)
        if lk.imag <= 0.0 or w < 2.0 * math.pi * 0.05 or w > 2.0 * math.pi * f_max_Hz:
            continue
        phi = vec[:n, k]
        e = np.abs(phi) ** 2 * np.diag(M)
        share = {name: float(e[i] / e.sum()) for i, name in enumerate(DOFS)}
        out.append(Mode(w / (2.0 * math.pi), float(-lk.real / w), share))
    return out


def undamped_Hz(p, carrier_locked: bool, tds_stuck: bool, tds_stage: int = 1) -> np.ndarray:
    """Undamped natural frequencies below F_MAX_HZ (the rigid mode left out), for the checks."""
    M, _, K = linear.matrices(p, carrier_locked, tds_stuck, tds_stage)
    f = np.sqrt(np.abs(sla.eigh(K, M, eigvals_only=True))) / (2.0 * math.pi)
    return np.sort(f[(f > 0.05) & (f < F_MAX_HZ)])


def crossings(mode_Hz: list[float], n_max_rpm: float) -> list[tuple[int, float, float]]:
    """(order, mode frequency [Hz], crossing crank speed [rpm]) of every order and mode that
    meet below n_max."""
    out = []
    for f in mode_Hz:
        for k in ORDERS:
            n = 60.0 * f / k
            if n <= n_max_rpm:
                out.append((k, f, n))
    return sorted(out, key=lambda c: c[2])


def mean_speed(t: np.ndarray, w_engine_rad_s: np.ndarray) -> np.ndarray:
    """The crank's mean speed [rad/s]: its speed low-passed at MEAN_SPEED_HZ, below the compression
    pulses (unchanged where the record is too short or too coarse for that)."""
    from twin.metrics import lowpass
    w = np.asarray(w_engine_rad_s, dtype=float)
    dt = float(np.median(np.diff(t)))
    return lowpass(w, dt, MEAN_SPEED_HZ) if len(w) > 10 and MEAN_SPEED_HZ < 0.5 / dt else w


def passage(t: np.ndarray, w_mean_rad_s: np.ndarray, n_rpm: float, window: tuple[float, float]
            ) -> tuple[float | None, float]:
    """(first time the crank's mean speed (mean_speed) reaches n, time it spends within
    ±DWELL_BAND of n) over the window [s]."""
    t = np.asarray(t, dtype=float)
    m = (t >= window[0]) & (t <= window[1])
    tt, n = t[m], np.asarray(w_mean_rad_s, dtype=float)[m] * RPM
    if len(tt) < 2:
        return None, 0.0
    reached = np.flatnonzero(n >= n_rpm)
    first = float(tt[reached[0]]) if len(reached) else None
    band = np.abs(n - n_rpm) <= DWELL_BAND * n_rpm
    return first, float(np.sum(band) * np.median(np.diff(tt)))


def analyse(sc, run=None) -> dict:
    """Everything `hevtwin modes` reports, for a resolved scenario (and its run, for the passages)."""
    p = parameters.build(sc)
    states = [(name, kw, modes(p, **kw)) for name, kw in STATES]
    out = {"states": states}
    if run is not None:
        m = run.metrics
        t, w = run.series["t_s"], run.series["w_engine_rad_s"]
        t0 = m["t0"] if m["t0"] is not None else t[0]
        tf = m["tf"] if m["tf"] is not None else t[-1]
        n_fire = float(np.max(w[(t >= t0) & (t <= tf)]) * RPM) if m["tf"] is None else float(w[t <= tf][-1] * RPM)
        w_mean = mean_speed(t, w)
        cranking = {name for name, _ in CRANKING}
        cross = []
        for name, _, ms in states:
            if name in cranking:
                for k, f, n in crossings([x.f_Hz for x in ms], n_fire):
                    first, dwell = passage(t, w_mean, n, (t0, tf))
                    cross.append({"state": name, "order": k, "f_Hz": f, "n_rpm": n, "t_s": first, "dwell_s": dwell})
        out.update(crossings=cross, n_fire_rpm=n_fire, t=t, w=w, w_mean=w_mean, window=(t0, tf))
    return out


def exudyn_undamped_Hz(sc, carrier_locked: bool) -> np.ndarray:
    """Undamped frequencies below F_MAX_HZ of the assembled Exudyn plant at rest (washers
    stuck; B1 applied or released), from Exudyn's own ODE2 eigenvalues: the check of the numpy
    model."""
    from bodies.layout import N_DOF
    from twin import assembly
    from twin.plant import ExudynPlant
    p = parameters.build(sc)
    z = np.zeros(N_DOF)
    plant = ExudynPlant(p, assembly.make_engine(sc, p.engine), 0.004, 0.004, z, z, (0.0, 0.0),
                        1.0e6 if carrier_locked else 0.0)
    try:
        plant.mbs.Assemble()
        f, _ = plant.mbs.ComputeODE2Eigenvalues(computeComplexEigenvalues=False, useAbsoluteValues=True,
                                                convert2Frequencies=True)
    finally:
        plant.release()
    f = np.sort(np.asarray(f))
    return f[(f > 0.05) & (f < F_MAX_HZ)]


def ring_down_Hz(sc, twist_deg: float = 2.0, duration_s: float = 4.0, step_s: float = 2e-4) -> tuple[float, float]:
    """(frequency of a free ring-down of the time-domain Exudyn model, the numpy model's damped
    frequency) of the crank-on-damper mode in the cranking state on the damper's first stage:
    B1 open, the washers' friction and the engine's drag removed (the linear model has neither),
    motors torque-free, everything at rest but the damper twisted by ``twist_deg`` (inside its
    first stage); the frequency from the mean period between upward zero crossings of the twist."""
    import exudyn as exu

    from bodies.engine_mean import MeanEngine
    from bodies.layout import N_DOF
    from twin.plant import ExudynPlant
    p = parameters.build(sc.with_overrides({"data.driveline.tds.hysteresis_torque_Nm": 0.0}))
    engine = MeanEngine(p.engine, coolant_temp_C=sc["engine.coolant_temp_C"],
                        manifold_pressure_kPa=sc["engine.manifold_pressure_kPa"])
    engine._coef = (0.0, 0.0, 0.0)                     # no drag: the free mode alone
    q0 = np.zeros(N_DOF)
    q0[INDEX["engine"]] = -math.radians(twist_deg)       # twist = theta_C - theta_E
    plant = ExudynPlant(p, engine, 0.004, 0.004, q0, np.zeros(N_DOF), (0.0, 0.0), 0.0)
    try:
        mbs = plant.mbs
        mbs.Assemble()
        ss = exu.SimulationSettings()
        ss.timeIntegration.numberOfSteps = int(round(duration_s / step_s))
        ss.timeIntegration.endTime = duration_s
        ss.timeIntegration.generalizedAlpha.spectralRadius = 1.0       # no numerical damping
        ss.timeIntegration.verboseMode = 0
        ss.solutionSettings.writeSolutionToFile = False
        twist = []
        n_e, n_c = plant.nodes[INDEX["engine"]], plant.nodes[INDEX["carrier"]]
        pos = exu.OutputVariableType.Coordinates

        def record(mbs_, t):
            twist.append(mbs_.GetNodeOutput(n_c, pos) - mbs_.GetNodeOutput(n_e, pos))
            return True
        mbs.SetPreStepUserFunction(record)
        exu.SolveDynamic(mbs, ss)
    finally:
        plant.release()
    x = np.asarray(twist) - np.mean(twist)
    up = np.flatnonzero((x[:-1] < 0.0) & (x[1:] >= 0.0))
    # the crossing times, interpolated between samples
    tc = (up + (-x[up] / (x[up + 1] - x[up]))) * step_s
    f_td = 1.0 / float(np.mean(np.diff(tc)))
    stage1 = modes(p, carrier_locked=False, tds_stuck=False, tds_stage=1)
    f_np = min(stage1, key=lambda m: abs(m.f_Hz - f_td)).f_Hz
    return f_td, f_np


def checks(sc) -> list[list[str]]:
    """The report's checks of the numpy model, as table rows (state, Exudyn, numpy, difference):
    Exudyn's own eigenfrequencies at rest (B1 locked and released, washers stuck), then the free
    ring-down of the time-domain model."""
    p = parameters.build(sc)
    rows = []
    for name, kw in STATES[:2]:
        f_exu, f_np = exudyn_undamped_Hz(sc, kw["carrier_locked"]), undamped_Hz(p, **kw)
        n = min(len(f_exu), len(f_np))
        rel = float(np.max(np.abs(f_exu[:n] - f_np[:n]) / f_np[:n])) if n else math.nan
        rows.append([name, ", ".join(f"{f:.2f}" for f in f_exu[:n]), ", ".join(f"{f:.2f}" for f in f_np[:n]),
                     f"{rel:.1e}"])
    f_td, f_lin = ring_down_Hz(sc)
    rows.append(["free ring-down, cranking on the damper's first stage (mean period between the twist's "
                 "zero crossings)", f"{f_td:.3f}", f"{f_lin:.3f}", f"{abs(f_td - f_lin) / f_lin:.1e}"])
    return rows
