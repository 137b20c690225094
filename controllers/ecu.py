"""The hybrid ECU: a discrete controller at a fixed sample time.

It sees only measured signals (speeds of crank, both motors and wheels, and
the B1 line pressure), differentiates speeds with a filtered first-order
differentiator, and returns torque commands for MG1/MG2, the B1 pressure
command and the fire flag. The simulator, not the ECU, decides when
``sample`` runs (every ``sample_time_s``); the ECU never touches the plant.

Per sample: mode sequence -> demanded engine acceleration (S-curve while
cranking, a proportional speed loop in ECVT) -> engine torque (map, or the
torque-compensation estimate) -> BC torque split -> change-rate limit ->
envelope saturation -> battery power limit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from . import basic_control as bc
from .sequencer import CRANK, ECVT, EV, Sequencer


@dataclass(frozen=True)
class EcuConfig:
    sample_time_s: float
    ring_demand_Nm: float            # D > 0: drive torque the ring must deliver (T_r_req = -D)
    compensation: bool
    scurve_a_1_s: float
    scurve_b_rad_s2: float
    scurve_c_s: float
    torque_rate_limit_Nm_s: float | None
    release_time_s: float
    brake_apply_pressure_Pa: float
    brake_open_pressure_Pa: float
    ignition_speed_rad_s: float
    ecvt_engine_speed_rad_s: float
    ecvt_speed_gain_1_s: float
    ecvt_alpha_max_rad_s2: float
    engine_demand_Nm: float
    engine_lag_s: float              # the ECU's model of the engine torque build-up after firing
    derivative_filter_s: float
    speed_filter_s: float = 0.01     # low-pass of the crank speed the mode sequence decides on
    ring_priority: bool = False      # MG1 at its envelope: MG2 re-split to keep the ring torque
    limit_rule: str = "net"          # which power the battery limits hold: "net" bus or "per_motor"


class FilteredDerivative:
    """y' ≈ filtered backward difference: first-order low-pass (time constant tau) of dx/dt."""

    def __init__(self, ts_s: float, tau_s: float):
        self.ts = ts_s
        self.k = ts_s / (tau_s + ts_s)
        self.prev: float | None = None
        self.value = 0.0

    def update(self, x: float) -> float:
        if self.prev is not None:
            self.value += self.k * ((x - self.prev) / self.ts - self.value)
        self.prev = x
        return self.value


class ECU:
    def __init__(self, cfg: EcuConfig, lever: bc.Lever, engine_map: Callable[[float], float],
                 mg1, mg2, power_limits_W: Callable[[], tuple[float, float]],
                 limit_torques: Callable):
        self.cfg, self.lever = cfg, lever
        self.engine_map = engine_map
        self.mg1, self.mg2 = mg1, mg2
        self.power_limits_W = power_limits_W
        self.limit_torques = limit_torques
        self.seq = Sequencer(cfg.release_time_s, cfg.brake_open_pressure_Pa, cfg.ignition_speed_rad_s)
        ts, tau = cfg.sample_time_s, cfg.derivative_filter_s
        self.d_e, self.d_1, self.d_2, self.d_wh = (FilteredDerivative(ts, tau) for _ in range(4))
        self.t_cmd = (0.0, 0.0)
        self.t_est = (0.0, 0.0)      # ECU's model of the motors' actual (lagged) torques
        self.fired = False
        self.t_fire_s: float | None = None
        self.w_e_filtered: float | None = None
        self.limited_by: str | None = None
        # per-sample constants: the motors' torque-lag decay over one sample, the speed-filter gain
        self._decay = (math.exp(-ts / mg1.torque_lag_s), math.exp(-ts / mg2.torque_lag_s))
        self._k_speed = ts / (cfg.speed_filter_s + ts)
        self._per_motor = cfg.limit_rule == "per_motor"

    # --- one sample -----------------------------------------------------------------------------
    def sample(self, t_s: float, w_e: float, w_mg1: float, w_mg2: float, w_wh: float,
               p_b1_Pa: float, u_dc_V: float | None = None, p_bus_W: float | None = None) -> dict:
        """One ECU sample from the measured signals (``p_bus_W``: the battery power measured at
        this sample, used only to skip the power-limit search when it is far from both limits)."""
        cfg, lv = self.cfg, self.lever
        a_e, a_1, a_2, a_wh = (self.d_e.update(w_e), self.d_1.update(w_mg1),
                               self.d_2.update(w_mg2), self.d_wh.update(w_wh))
        # the motors' torque response to the last command (first-order lag model)
        (c1, c2), (e1, e2), (d1, d2) = self.t_cmd, self.t_est, self._decay
        self.t_est = (c1 + (e1 - c1) * d1, c2 + (e2 - c2) * d2)
        # the ignition decision uses a low-passed crank speed: the raw speed swings with every
        # compression pulse, and a threshold on it would fire on a ripple peak
        wf = self.w_e_filtered
        self.w_e_filtered = w_e if wf is None else wf + self._k_speed * (w_e - wf)
        stage = self.seq.update(t_s, p_b1_Pa, self.w_e_filtered)
        if stage == ECVT and not self.fired:
            self.fired, self.t_fire_s = True, t_s
        t_r_req = -cfg.ring_demand_Nm
        brake_cmd = cfg.brake_apply_pressure_Pa if stage == EV else 0.0

        if stage == EV:
            t1, t2 = bc.ev_torques(t_r_req, lv)
            alpha_des, t_eng = 0.0, 0.0
        else:
            if stage == CRANK:
                x = t_s - self.seq.stage_start_s[CRANK]
                alpha_des = bc.scurve_alpha(x, cfg.scurve_a_1_s, cfg.scurve_b_rad_s2, cfg.scurve_c_s)
            elif stage == ECVT:
                alpha_des = cfg.ecvt_speed_gain_1_s * (cfg.ecvt_engine_speed_rad_s - w_e)
                alpha_des = max(-cfg.ecvt_alpha_max_rad_s2, min(cfg.ecvt_alpha_max_rad_s2, alpha_des))
            else:  # RELEASE: hold the engine still
                alpha_des = 0.0
            if cfg.compensation:
                t_eng = bc.estimate_engine_torque(a_1, a_2, self.t_est[0], self.t_est[1], lv)
            else:
                t_eng = self.engine_map(w_e)
                if self.fired:
                    s = math.exp(-(t_s - self.t_fire_s) / cfg.engine_lag_s)
                    t_eng = t_eng * s + cfg.engine_demand_Nm * (1.0 - s)
            t1, t2 = bc.bc_torques(t_r_req, t_eng, alpha_des, a_wh, lv)
            if cfg.ring_priority:
                t1, t2 = bc.keep_ring_torque(t1, t2, self.mg1.max_torque_Nm(w_mg1, u_dc_V), lv)

        t1, t2 = self._rate_limit(t1, t2)
        t1, t2, self.limited_by = self._limit(t1, t2, w_mg1, w_mg2, a_1, a_2, u_dc_V, p_bus_W)
        self.t_cmd = (t1, t2)
        return {"stage": stage, "t_mg1_cmd": t1, "t_mg2_cmd": t2, "brake_cmd_Pa": brake_cmd,
                "fire": self.fired, "alpha_e_des": alpha_des, "t_eng_used": t_eng,
                "alpha_e_meas": a_e, "limited_by": self.limited_by}

    def _limit(self, t1, t2, w1, w2, a1, a2, u_dc_V, p_bus_W=None):
        """Envelope saturation of the commands, then the battery power limit applied to the
        power the motors will actually draw at the next sample: speeds extrapolated with the
        measured accelerations, torques through the motors' first-order lag. If that predicted
        point violates a limit, it is limited (rule of ``limit_torques``) and the commands are
        chosen so the lagged torques arrive exactly there (deadbeat on the known lag)."""
        ts = self.cfg.sample_time_s
        mg1, mg2 = self.mg1, self.mg2
        m1, m2 = mg1.max_torque_Nm(w1, u_dc_V), mg2.max_torque_Nm(w2, u_dc_V)
        c1, c2 = max(-m1, min(m1, t1)), max(-m2, min(m2, t2))          # saturate
        why = "mg1_envelope" if c1 != t1 else ("mg2_envelope" if c2 != t2 else None)
        (d1, d2), (e1, e2) = self._decay, self.t_est
        p1, p2 = c1 + (e1 - c1) * d1, c2 + (e2 - c2) * d2
        wn1, wn2 = w1 + a1 * ts, w2 + a2 * ts
        limits = self.power_limits_W()
        if p_bus_W is not None and far_inside(p_bus_W, (p1, p2), (wn1, wn2), self.t_est, (w1, w2), limits,
                                              each=self._per_motor):
            return c1, c2, why
        l1, l2, active = self.limit_torques(p1, p2, wn1, wn2, mg1, mg2, u_dc_V, *limits)
        if active is not None and active.endswith(("charge_limit", "discharge_limit")):
            c1 = saturate((l1 - e1 * d1) / (1.0 - d1), m1)
            c2 = saturate((l2 - e2 * d2) / (1.0 - d2), m2)
            why = active
        return c1, c2, why

    def _rate_limit(self, t1: float, t2: float) -> tuple[float, float]:
        r = self.cfg.torque_rate_limit_Nm_s
        if r is None:
            return t1, t2
        d = r * self.cfg.sample_time_s
        p1, p2 = self.t_cmd
        return p1 + max(-d, min(d, t1 - p1)), p2 + max(-d, min(d, t2 - p2))


def far_inside(p_meas_W, t_next, w_next, t_now, w_now, limits, margin=0.8, slack_W=3000.0,
               each: bool = False) -> bool:
    """Conservative screen: True when the power at the next sample certainly stays within the
    battery limits, so the limit search can be skipped. The change of mechanical power is
    counted twice (losses change with it) plus a fixed slack for the copper/inverter losses of
    a torque change, against 80 % of each limit. With ``each`` (the per-motor rule) every
    motor's own predicted power, its mechanical power with 30 % for losses plus the slack,
    must also lie inside 80 % of both limits."""
    (tn1, tn2), (wn1, wn2), (t1, t2), (w1, w2) = t_next, w_next, t_now, w_now
    dp = abs((tn1 * wn1 + tn2 * wn2) - (t1 * w1 + t2 * w2))
    bound = 2.0 * dp + slack_W
    charge_max, discharge_max = limits
    if each:
        lim = margin * min(charge_max, discharge_max)
        if 1.3 * abs(tn1 * wn1) + slack_W >= lim or 1.3 * abs(tn2 * wn2) + slack_W >= lim:
            return False
    return p_meas_W + bound < margin * discharge_max and p_meas_W - bound > -margin * charge_max


def saturate(t: float, limit: float) -> float:
    return max(-limit, min(limit, t))


def battery_aware_limit(t1, t2, w1, w2, mg1, mg2, u_dc_V, charge_max_W, discharge_max_W, *, i1, i2,
                        rule: str = "net"):
    """Envelope saturation, then the battery power limit (rule in controllers.power_limit:
    the ring torque is protected, the cranking torque gives way first).
    Returns (T_MG1, T_MG2, name of the active constraint or None)."""
    from .power_limit import limit_motor_torques
    a, b, info = limit_motor_torques(t1, t2, w1, w2, mg1, mg2, u_dc_V, charge_max_W, discharge_max_W,
                                     i1=i1, i2=i2, rule=rule)
    return a, b, info["active"]
