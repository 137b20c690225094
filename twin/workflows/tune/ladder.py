"""The ladder of solver settings: a Setting (integrator, step, rho_inf, ECU and output sample times),
the reference setting and the default and quick ladders."""
from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Any, Iterable

from twin.errors import ScenarioError


INTEGRATOR_ORDER = ("generalized_alpha", "trapezoidal", "rk44")
#: steps tried per integrator (all divide the default 0.5 ms output / 1 ms ECU sample times).
#: rk44 is unstable above h ≈ 2.5e-5 on this model (mesh modes up to ~16 kHz): 5e-5 is in the
#: ladder on purpose, as the stability probe, and is expected to be flagged ``diverged``.
STEPS = {
    "generalized_alpha": (5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2e-3),
    "trapezoidal": (1e-4, 2.5e-4, 5e-4, 1e-3),
    "rk44": (2e-5, 2.5e-5, 5e-5),
}
IMPLICIT_FALLBACK_STEPS = (1e-4, 5e-4, 1e-3)
#: steps around which rho_inf, the ECU sample time and the output sample time are varied
PROBE_STEPS = (1e-4, 5e-4, 1e-3)
SPECTRAL_RADII = (0.0, 0.5, 1.0)
ECU_FACTORS = (2, 5)          # × the scenario's control.sample_time_s
OUTPUT_FACTORS = (2, 4)       # × the scenario's output.sample_time_s
QUICK_STEPS = (1e-4, 5e-4, 1e-3)

#: the fine reference: RK44 at 1e-5 (explicit: no Newton solve that could settle a stick-slip
#: switch of the TDS washers or the brake differently). With the mean engine's torque evaluated at
#: every Newton iterate (issue 10m) the tight generalized-alpha 2e-5 solve took the other course at
#: the washers' stick-slip at 0.41 s (jerk trace 5.1 % off RK44 at 1e-5 and 2e-5, which agree to
#: 0.001 %); RK44 at 2e-5 vs 1e-5: crank-angle 0.005 % / 0.40 % / 0.07 % (j_max / jerk / omega_e),
#: mean 0.000 / 0.001 / 0.000 %. Cost 1-3 s per reference run.
REFERENCE_INTEGRATOR = "rk44"
REFERENCE_STEP_S = 1e-5
#: the Newton solve of an implicit reference (--ref-integrator generalized_alpha): converged tightly, the Jacobian renewed
#: every step. With the run defaults' loose solve (relative tolerance 1e-5, the first Jacobian kept)
#: the 2e-5 reference itself stopped short: the mean engine's TDS stick-slip at 0.41 s took another
#: course (jerk trace 8 % off, j_max 0.5 %) than the converged solution, which RK44 at 2e-5 and
#: 1e-5 and generalized-alpha at 1e-5 with this solve all give (within 0.01 %).
REFERENCE_NEWTON = {"solver.newton_relative_tolerance": 1e-8, "solver.newton_jacobian_every_step": True}

_MULTIPLE_RTOL = 1e-6


@dataclass(frozen=True)
class Setting:
    """One point of the ladder: the solver keys of a scenario."""
    integrator: str
    step_s: float
    spectral_radius: float
    control_sample_s: float
    output_sample_s: float
    tight_newton: bool = False      # REFERENCE_NEWTON instead of the scenario's Newton settings

    def overrides(self) -> dict[str, Any]:
        o = {"solver.integrator": self.integrator, "solver.step_s": self.step_s,
             "solver.spectral_radius": self.spectral_radius,
             "control.sample_time_s": self.control_sample_s,
             "output.sample_time_s": self.output_sample_s}
        if self.tight_newton:
            o.update(REFERENCE_NEWTON)
        return o

    def run_overrides(self) -> dict[str, Any]:
        """What a tune run of this setting sets: its overrides, and no retry (a setting whose
        Newton solve fails is reported as failed, not silently run with other settings)."""
        return {**self.overrides(), "solver.retry": False}

    def key(self) -> tuple:
        return (self.integrator, _r(self.step_s), _r(self.spectral_radius), _r(self.control_sample_s),
                _r(self.output_sample_s), self.tight_newton)

    def label(self) -> str:
        s = f"{self.integrator} h={self.step_s:g}"
        if self.integrator == "generalized_alpha":
            s += f" rho={self.spectral_radius:g}"
        s += f" ecu={self.control_sample_s:g} out={self.output_sample_s:g}"
        return s + (" tight Newton" if self.tight_newton else "")


def _r(x: float) -> float:
    return float(f"{x:.9g}")


def order_key(s: Setting) -> tuple:
    """Ladder order: integrator (INTEGRATOR_ORDER), then step, ECU and output sample time
    ascending, then rho_inf descending (less numerical damping first)."""
    i = INTEGRATOR_ORDER.index(s.integrator) if s.integrator in INTEGRATOR_ORDER else len(INTEGRATOR_ORDER)
    return (i, s.integrator, s.step_s, s.control_sample_s, s.output_sample_s, -s.spectral_radius)


def is_multiple(a: float, h: float) -> bool:
    """a is a whole number (≥ 1) of steps h."""
    if h <= 0 or a <= 0:
        return False
    n = round(a / h)
    return n >= 1 and abs(a - n * h) <= _MULTIPLE_RTOL * a


def snap_up(a: float, h: float) -> float:
    """The smallest whole multiple of h that is ≥ a (a itself when it already is one)."""
    if is_multiple(a, h):
        return a
    return _r(max(1, math.ceil(a / h - 1e-9)) * h)


def validate_setting(s: Setting) -> list[str]:
    """What is wrong with a setting (empty when it is valid). Sample times must be whole
    multiples of the step: the ECU then samples on its own grid, and the output grid is
    uniform, which the jerk filter assumes (a 0.5 ms output at h = 2e-4 records at
    alternating 0.4/0.6 ms and inflates j_max by ~8 %)."""
    p = []
    if s.integrator not in INTEGRATOR_ORDER:
        p.append(f"unknown integrator {s.integrator!r}")
    if not (s.step_s > 0 and math.isfinite(s.step_s)):
        p.append(f"step {s.step_s!r} must be > 0")
        return p
    if not 0.0 <= s.spectral_radius <= 1.0:
        p.append(f"spectral radius {s.spectral_radius:g} outside [0, 1]")
    for name, v in (("ECU sample time", s.control_sample_s), ("output sample time", s.output_sample_s)):
        if v < s.step_s * (1 - _MULTIPLE_RTOL):
            p.append(f"{name} {v:g} s is shorter than the step {s.step_s:g} s")
        elif not is_multiple(v, s.step_s):
            p.append(f"{name} {v:g} s is not a whole multiple of the step {s.step_s:g} s")
    return p


def base_setting(sc) -> Setting:
    """The scenario's own solver setting."""
    return Setting(sc["solver.integrator"], sc["solver.step_s"], sc["solver.spectral_radius"],
                   sc["control.sample_time_s"], sc["output.sample_time_s"])


def reference_setting(base: Setting, integrator: str = REFERENCE_INTEGRATOR,
                      step_s: float = REFERENCE_STEP_S) -> Setting:
    """The fine reference: the scenario's sample times and rho_inf at a fine step; an implicit
    integrator solves Newton tightly (REFERENCE_NEWTON), so the reference is the converged solution
    and not the run defaults' looser solve."""
    ref = Setting(integrator, step_s, base.spectral_radius, base.control_sample_s, base.output_sample_s,
                  tight_newton=integrator != "rk44")
    problems = validate_setting(ref)
    if problems:
        raise ScenarioError("reference setting: " + "; ".join(problems)
                            + " (choose --ref-step so that it divides the ECU and output sample times)")
    return ref


def _fit(s: Setting) -> Setting:
    """Raise the sample times to whole multiples of the step (coarse steps need that)."""
    return replace(s, control_sample_s=snap_up(s.control_sample_s, s.step_s),
                   output_sample_s=snap_up(s.output_sample_s, s.step_s))


def finish_ladder(rows: Iterable[Setting], reference: Setting | None = None) -> list[Setting]:
    """Valid, distinct settings (the reference left out), in ladder order."""
    seen = set() if reference is None else {reference.key()}
    out = []
    for s in rows:
        if validate_setting(s) or s.key() in seen:
            continue
        seen.add(s.key())
        out.append(s)
    return sorted(out, key=order_key)


def default_ladder(base: Setting, reference: Setting | None = None,
                   integrators: Iterable[str] = INTEGRATOR_ORDER) -> list[Setting]:
    rows = []
    for integ in integrators:
        for h in STEPS.get(integ, IMPLICIT_FALLBACK_STEPS):
            rows.append(_fit(Setting(integ, h, base.spectral_radius, base.control_sample_s, base.output_sample_s)))
    ga = "generalized_alpha"
    if ga in integrators:
        for h in PROBE_STEPS:
            for rho in SPECTRAL_RADII:
                rows.append(_fit(Setting(ga, h, rho, base.control_sample_s, base.output_sample_s)))
            for k in ECU_FACTORS:
                rows.append(_fit(Setting(ga, h, base.spectral_radius, _r(k * base.control_sample_s),
                                         base.output_sample_s)))
            for k in OUTPUT_FACTORS:
                rows.append(_fit(Setting(ga, h, base.spectral_radius, base.control_sample_s,
                                         _r(k * base.output_sample_s))))
    return finish_ladder(rows, reference)


def quick_ladder(base: Setting, reference: Setting | None = None) -> list[Setting]:
    """Three generalized-alpha steps at the scenario's sample times."""
    return finish_ladder((_fit(Setting("generalized_alpha", h, base.spectral_radius, base.control_sample_s,
                                       base.output_sample_s)) for h in QUICK_STEPS), reference)


LADDERS = {"default": default_ladder, "quick": quick_ladder}
