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

The law is written once, in controllers/ecu_kernel.py (compiled in place; interpreted under
``HEVTWIN_PYTHON_ECU=1``); :class:`ECU` is its view: the settings and state vectors with names,
one sample with the measured signals, and the law's error codes as messages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable


from bodies.dc_bus_kernel import motor_blocks

from . import basic_control as bc
from . import ecu_kernel as law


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
    crank_speed_gain_1_s: float = 0.0    # speed feedback on the S-curve's target while cranking (0: none)
    active_damping_Nm_s_rad: float = 0.0  # anti-jerk damping of the drive shaft's twist rate (0: none)


class ECU:
    """The ECU of one run: its parameter vector ``P`` (settings, lever, motors, engine map) packed
    once, its state vector ``S``, and the battery's present power limits."""

    def __init__(self, cfg: EcuConfig, lever: bc.Lever, engine_map: dict, mg1, mg2,
                 power_limits_W: Callable[[], tuple[float, float]]):
        """``engine_map``: the engine's ``motoring_map_params()``; mg1, mg2: bodies.pmsm.PMSM;
        ``power_limits_W``: the battery's (charge, discharge) limits [W, magnitudes]."""
        self.cfg = cfg
        self.power_limits_W = power_limits_W
        self.P = law.pack(cfg, lever, engine_map, motor_blocks(mg1, mg2), (mg1.torque_lag_s, mg2.torque_lag_s))
        self.S = law.initial_state(cfg.release_time_s, cfg.ring_demand_Nm)
        self.state = law.STATE.view(self.S)         # the state by name (the law writes S in place)
        self.map_signed = engine_map["kind"] == "polynomial"
        self.map_band = float(engine_map["band_rad_s"])

    # --- one sample -----------------------------------------------------------------------------
    def sample(self, t_s: float, w_e: float, w_mg1: float, w_mg2: float, w_wh: float,
               p_b1_Pa: float, u_dc_V: float, p_bus_W: float | None = None) -> dict:
        """One ECU sample from the measured signals (``p_bus_W``: the battery power measured at
        this sample, used only to skip the power-limit search when it is far from both limits)."""
        chg, dis = self.power_limits_W()
        th = 0.0 if self.cfg.compensation else law.map_tanh_input(w_e, self.map_signed, self.map_band)
        err, stage, t1, t2, brake, fire, alpha, t_eng, a_e, why = law.sample(
            self.S, self.P, t_s, w_e, w_mg1, w_mg2, w_wh, p_b1_Pa, u_dc_V,
            math.nan if p_bus_W is None else p_bus_W, chg, dis, th)
        if err:
            raise ValueError(self._message(err, w_mg1, w_mg2, u_dc_V, chg, dis))
        return {"stage": stage, "t_mg1_cmd": t1, "t_mg2_cmd": t2, "brake_cmd_Pa": brake,
                "fire": fire, "alpha_e_des": alpha, "t_eng_used": t_eng,
                "alpha_e_meas": a_e, "limited_by": law.primary_limit(why), "limits_mask": why}

    @staticmethod
    def _message(err, w1, w2, u, chg, dis) -> str:
        if err == law.ERR_VOLTAGE:
            return f"ECU: bus voltage u_dc = {u!r} V is not a positive number"
        if err in (law.ERR_MG1_SPEED, law.ERR_MG2_SPEED):
            name, w = ("MG1", w1) if err == law.ERR_MG1_SPEED else ("MG2", w2)
            return (f"ECU: {name} at {w:.4g} rad/s is beyond its field-weakening limit at "
                    f"u_dc = {u:.4g} V (no torque can be commanded)")
        return (f"ECU: the battery-limit search got unusable inputs (speeds {w1!r}, {w2!r} rad/s, "
                f"u_dc = {u!r} V, limits {chg!r}, {dis!r} W)")

    # --- the state, by name (law.STATE) ----------------------------------------------------------
    t_cmd = property(lambda self: (self.state.cmd_mg1, self.state.cmd_mg2),
                     lambda self, v: self._set_pair("cmd", v),
                     doc="(MG1, MG2) torque commands of the last sample [N·m]")
    t_est = property(lambda self: (self.state.est_mg1, self.state.est_mg2),
                     lambda self, v: self._set_pair("est", v),
                     doc="the ECU's model of the motors' actual (lagged) torques [N·m]")

    def _set_pair(self, what, v):
        v1, v2 = v
        setattr(self.state, f"{what}_mg1", v1)
        setattr(self.state, f"{what}_mg2", v2)

    @property
    def fired(self) -> bool:
        return bool(self.state.fired)

    @property
    def t_fire_s(self) -> float | None:
        t = self.state.t_fire_s
        return None if math.isnan(t) else t

    @property
    def w_e_filtered(self) -> float | None:
        return self.state.w_filtered if self.state.has_w_filtered else None

    @property
    def limited_by(self) -> str | None:
        return law.primary_limit(int(self.state.limited))

    @property
    def stage(self) -> int:
        return int(self.state.stage)

    @property
    def stage_start_s(self) -> dict:
        """Stage -> the time it began [s], for the stages begun so far."""
        starts = self.state.stage_start_s.tolist()
        return {stage: t for stage, t in enumerate(starts, start=1) if not math.isnan(t)}

    @property
    def release_time_s(self) -> float:
        return self.state.release_time_s

    @release_time_s.setter
    def release_time_s(self, t_s: float) -> None:
        self.state.release_time_s = t_s

    @property
    def ring_demand_Nm(self) -> float:
        """D > 0: the drive torque the ring must deliver, from the next sample."""
        return self.state.ring_demand_Nm

    @ring_demand_Nm.setter
    def ring_demand_Nm(self, torque_Nm: float) -> None:
        self.state.ring_demand_Nm = torque_Nm
