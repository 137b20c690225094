"""DC bus: both motor-generators share the battery.

    P_bus = P_MG1(T1, w1, u_dc) + P_MG2(T2, w2, u_dc)      [W, > 0 discharging]

Sampled at the ECU rate with the motors' *actual* (lagged) torques; the battery
is integrated with the trapezoidal mean of the bus power over each interval,
and a ledger keeps the energies for the balance

    battery chemical energy = mechanical work + motor/inverter losses + I²R losses.

The bus voltage seen by the motors is the battery's terminal voltage of the
previous sample (a one-sample lag that removes the algebraic loop).
"""
from __future__ import annotations

import math


def _operating_point(mg, torque_Nm, omega_rad_s, u_dc_V):
    """(torque saturated to the envelope, electrical power [W]) of a motor: ``mg.saturate`` then
    ``mg.electrical_power_W`` -- for a :class:`bodies.pmsm.PMSM` on one speed context (the same
    arithmetic without the repeated argument checks and look-ups)."""
    ctx = getattr(mg, "_ctx", None)
    if ctx is None or not math.isfinite(torque_Nm):
        t = mg.saturate(torque_Nm, omega_rad_s, u_dc_V)
        return t, mg.electrical_power_W(t, omega_rad_s, u_dc_V)
    c = ctx(omega_rad_s, u_dc_V)
    tm = c.t_max
    t = min(max(float(torque_Nm), -tm), tm)
    return t, mg._power_ctx(t, c)


class DcBus:
    def __init__(self, battery, mg1, mg2):
        self.battery, self.mg1, self.mg2 = battery, mg1, mg2
        self._prev = None                  # (P_bus, P_mech, P_loss) of the previous sample
        self.work_mech_J = 0.0
        self.loss_motors_J = 0.0
        self.last: dict = {}

    @property
    def voltage_V(self) -> float:
        return self.battery.voltage_V

    def sample(self, dt_s: float, t1_Nm: float, w1_rad_s: float, t2_Nm: float, w2_rad_s: float) -> dict:
        u = self.battery.voltage_V
        t1, p1 = _operating_point(self.mg1, t1_Nm, w1_rad_s, u)
        t2, p2 = _operating_point(self.mg2, t2_Nm, w2_rad_s, u)
        p_mech = t1 * w1_rad_s + t2 * w2_rad_s
        p_bus = p1 + p2
        p_loss = p_bus - p_mech
        if self._prev is not None:
            pb0, pm0, pl0 = self._prev
            self.battery.step(0.5 * (p_bus + pb0), dt_s)
            self.work_mech_J += 0.5 * (p_mech + pm0) * dt_s
            self.loss_motors_J += 0.5 * (p_loss + pl0) * dt_s
        self._prev = (p_bus, p_mech, p_loss)
        self.last = {"P_bus_W": p_bus, "P_mg1_W": p1, "P_mg2_W": p2, "u_dc_V": self.battery.voltage_V,
                     "i_batt_A": getattr(self.battery, "current_A", 0.0), "soc_pct": self.battery.soc_pct}
        return self.last
