"""Tolerances, result rows and the recommendation: the qualifying setting with the least wall time."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
import math

from .ladder import Setting, order_key
from .measures import TRACES, _fmt_err, ecu_slips, growing


CRITERIA = ("j_max", "jerk", "speed", "accel", "t_start")
CRITERION_TEXT = {"j_max": "j_max (rel.)", "jerk": "jerk trace (rel.)", "speed": "engine speed trace (rel.)",
                  "accel": "vehicle accel. trace (rel.)", "t_start": "t_start (abs., s)"}
UNSTABLE_FACTOR = 10.0


@dataclass
class Tolerances:
    """Each None = reported, not checked. t_start defaults to one ECU sample time of the
    scenario (t_start is measured on that grid). The jerk *trace* default is looser than
    j_max's: the TDS friction washers stick at slightly different twists for different steps,
    which moves the post-ignition jerk wiggles by 1–3 % of j_max even between h = 1e-5 and
    2e-5, so a 1 % trace tolerance cannot be verified on the baseline."""
    j_max: float | None = 0.01
    jerk: float | None = 0.05
    speed: float | None = 0.01
    accel: float | None = None
    t_start: float | None = None

    def checked(self) -> dict[str, float]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass
class Row:
    setting: Setting
    is_reference: bool = False
    status: str = "ok"                  # ok | not_started | diverged | unstable | invalid
    message: str = ""
    wall_s: float | None = None         # min over the repeats
    wall_all_s: list = field(default_factory=list)
    sim_time_s: float | None = None
    rtf: float | None = None
    j_max: float | None = None
    t_start: float | None = None
    errors: dict = field(default_factory=dict)
    error_at_s: dict = field(default_factory=dict)
    growing: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    ecu_slips: int = 0
    recommended: bool = False

    @property
    def ran(self) -> bool:
        return self.status in ("ok", "not_started", "unstable")

    @property
    def qualifies(self) -> bool:
        return not self.is_reference and self.status in ("ok", "not_started") and not self.failed

    def flags(self) -> str:
        f = []
        if self.is_reference:
            f.append("REF")
        if self.recommended:
            f.append("RECOMMENDED")
        if self.status == "diverged":
            f.append("DIVERGED")
        elif self.status == "unstable":
            f.append("UNSTABLE")
        elif self.status == "invalid":
            f.append("INVALID")
        elif not self.is_reference:
            f.append("ok" if not self.failed else "over:" + ",".join(self.failed))
        if self.ecu_slips:
            f.append(f"ecu-slip x{self.ecu_slips}")
        return " ".join(f)


def within(error: float, tolerance: float) -> bool:
    """error <= tolerance, up to round-off: t_start lies on the ECU's grid, so a start one sample
    off the reference differs by the sample time computed as a difference of two sums of steps
    (0.653 - 0.652 = 0.0010000000000000009; against the RK44 reference's 1e-5 steps 1.1e-12 over),
    which is "one ECU sample" and passes (slack 1e-6 of the tolerance: 1 ns on 1 ms)."""
    return error <= tolerance * (1.0 + 1e-6)


def evaluate(row: Row, tol: Tolerances, ref_status: str = "ok") -> Row:
    """Fill row.failed from its errors, and mark it unstable when an error is far over its
    tolerance and still growing (or non-finite)."""
    if not row.ran:
        row.failed = []
        return row
    checked = tol.checked()
    row.failed = [c for c in CRITERIA if c in checked and not within(row.errors.get(c, math.inf), checked[c])]
    if row.status != ref_status and not row.is_reference:
        row.failed.append("status")
    nonfinite = any(not math.isfinite(row.errors.get(c, 0.0)) for c in TRACES)
    far = [c for c in TRACES if c in checked and row.errors.get(c, 0.0) > UNSTABLE_FACTOR * checked[c]
           and row.growing.get(c)]
    if nonfinite or far or (row.j_max is not None and not math.isfinite(row.j_max)):
        row.status = "unstable"
        row.message = row.message or ("non-finite output" if nonfinite else
                                      "error " + ", ".join(far) + f" > {UNSTABLE_FACTOR:g}x tolerance and growing")
    return row


def common_failures(rows: list[Row], share: float = 0.75) -> list[str]:
    """A note for each criterion that most of the ladder fails: then the reference itself, or a
    threshold in the model (an ignition speed barely reached), is the likely cause, not the steps."""
    ran = [r for r in rows if r.ran and not r.is_reference]
    if len(ran) < 4:
        return []
    common = [(c, sum(c in r.failed for r in ran)) for c in (*CRITERIA, "status")]
    common = [(c, n) for c, n in common if n >= share * len(ran)]
    if not common:
        return []
    what = ", ".join(f"{CRITERION_TEXT.get(c, c)} ({n} of {len(ran)})" for c, n in common)
    return [f"most settings fail {what} against the reference: the reference may be the odd one out, or "
            "the model sensitive there (e.g. an ignition speed barely reached); compare with --ref-step 1e-5 "
            "or --ref-integrator rk44"]


@dataclass
class Recommendation:
    row: Row | None
    reason: str
    near: list = field(default_factory=list)   # other qualifying rows within 10 % of its cost


def recommend(rows: list[Row], tol: Tolerances | None = None, near_frac: float = 0.10) -> Recommendation:
    """Cheapest (least wall time) qualifying setting; refuses (row None) when none qualifies.
    With `tol`, settings within `near_frac` of the least wall time count as equally cheap and
    the one with the most margin to the tolerances is taken."""
    ok = [r for r in rows if r.qualifies and r.wall_s is not None and math.isfinite(r.wall_s)]
    if not ok:
        ran = [r for r in rows if r.ran and not r.is_reference]
        why = "no setting of the ladder is within the tolerances"
        if ran:
            best = {}
            for r in ran:
                for c in r.failed:
                    if c in r.errors and (c not in best or r.errors[c] < best[c]):
                        best[c] = r.errors[c]
            if best:
                why += " (smallest errors over the ladder: " + ", ".join(
                    f"{c} {_fmt_err(c, v)}" for c, v in best.items()) + ")"
        return Recommendation(None, why)
    ok.sort(key=lambda r: (r.wall_s, order_key(r.setting)))
    cheapest = ok[0].wall_s
    tied = [r for r in ok if r.wall_s <= cheapest * (1 + near_frac)]
    if tol is not None and len(tied) > 1:
        # wall times are noisy (±10 % between repeats on a busy machine): among the settings that
        # cost within near_frac of the cheapest, take the one with the most margin to its tolerances
        best = min(tied, key=lambda r: (margin(r, tol), r.wall_s, order_key(r.setting)))
        why = (f"cheapest of {len(ok)} qualifying settings (of the {len(tied)} within {near_frac:.0%} of the least "
               f"wall time, the one with the largest margin: worst error/tolerance {margin(best, tol):.2f})")
    else:
        best = ok[0]
        why = f"cheapest of {len(ok)} qualifying settings"
    near = [r for r in tied if r is not best]
    return Recommendation(best, why, near)


def margin(row: Row, tol: Tolerances) -> float:
    """Worst error / tolerance over the checked criteria (< 1 = within all tolerances)."""
    return max((row.errors.get(c, math.inf) / v for c, v in tol.checked().items()), default=0.0)
