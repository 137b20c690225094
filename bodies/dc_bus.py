"""DC bus: both motor-generators share the battery.

    P_bus = P_MG1(T1, w1, u_dc) + P_MG2(T2, w2, u_dc)      [W, > 0 discharging]

Sampled at the ECU rate with the motors' *actual* (lagged) torques; the battery
is integrated with the trapezoidal mean of the bus power over each interval,
and a ledger keeps the energies for the balance

    battery chemical energy = mechanical work + motor/inverter losses + I²R losses.

The bus voltage seen by the motors is the battery's terminal voltage of the
previous sample (a one-sample lag that removes the algebraic loop).

The law is written once, in bodies/dc_bus_kernel.py (compiled in place; interpreted under
``HEVTWIN_PYTHON_ECU=1``); :class:`DcBus` is its view: the parameter vector ``P`` packed once,
the state vector ``S`` (:data:`bodies.dc_bus_kernel.STATE`, the battery's state a block of it) by
name, one sample, and a failed sample's message (the motor's or the battery's own).
"""
from __future__ import annotations

from . import dc_bus_kernel as _kernel


class DcBus:
    def __init__(self, battery, mg1, mg2):
        """battery: a bodies.battery.Battery; mg1, mg2: bodies.pmsm.PMSM."""
        self.battery, self.mg1, self.mg2 = battery, mg1, mg2
        self.P = _kernel.pack(mg1, mg2, battery)
        self.S = _kernel.STATE.zeros()
        self.state = _kernel.STATE.view(self.S)     # has_prev, P_bus_prev_W, ..., by name
        battery.share_state(self.state.battery)     # the battery's state: a block of the bus's
        self.last: dict = {}

    @property
    def voltage_V(self) -> float:
        return self.battery.voltage_V

    @property
    def work_mech_J(self) -> float:
        """Mechanical work the motors did since the start [J] (trapezoidal over the samples)."""
        return self.state.work_mech_J

    @property
    def loss_motors_J(self) -> float:
        """Motor and inverter losses since the start [J]."""
        return self.state.loss_motors_J

    def sample(self, dt_s: float, t1_Nm: float, w1_rad_s: float, t2_Nm: float, w2_rad_s: float) -> dict:
        """One sample with the motors' actual torques [N·m] and speeds [rad/s] over the interval
        dt_s since the last: the bus and battery values (a ValueError, the component's own, when a
        motor has no operating point or the battery refuses the step; nothing is changed then)."""
        err, p_bus, p1, p2, u, i, soc, _, _ = _kernel.sample(self.S, self.P, float(dt_s), float(t1_Nm),
                                                             float(w1_rad_s), float(t2_Nm), float(w2_rad_s))
        if err:
            raise self.error(err, p_bus, dt_s, t1_Nm, w1_rad_s, t2_Nm, w2_rad_s)
        self.last = {"P_bus_W": p_bus, "P_mg1_W": p1, "P_mg2_W": p2, "u_dc_V": u, "i_batt_A": i, "soc_pct": soc}
        return self.last

    def error(self, err: int, detail: float, dt_s, t1_Nm, w1_rad_s, t2_Nm, w2_rad_s) -> ValueError:
        """The ValueError of a sample the law refused (``err``, ``detail`` as dc_bus_kernel.sample
        returns them), in the words of the component that refuses it: the motor's (its envelope
        and power at the present bus voltage) or the battery's (its step at the power asked)."""
        try:
            if err == _kernel.ERR_BATTERY:
                self.battery.check_step(detail, dt_s)
            else:
                mg, T, w = (self.mg1, t1_Nm, w1_rad_s) if err == _kernel.ERR_MG1 else (self.mg2, t2_Nm, w2_rad_s)
                u = self.battery.voltage_V
                mg.electrical_power_W(mg.saturate(T, w, u), w, u)
        except ValueError as exc:
            return exc
        return ValueError(f"DC bus: the sample failed (code {err}) at torques {t1_Nm!r}, {t2_Nm!r} N·m, "
                          f"speeds {w1_rad_s!r}, {w2_rad_s!r} rad/s")
