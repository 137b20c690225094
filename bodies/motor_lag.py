"""The motors' torque response: a first-order lag of the commanded torque, exact in time.

:func:`lagged_torque_Nm` is the law, written once: evaluated on floats by :class:`LaggedTorque`
and by the per-sample chain (twin/sample_kernel.py, compiled), and recorded as Exudyn's symbolic
load function of each motor (``exp`` = exudyn.symbolic's).
"""
from __future__ import annotations

import math

import exudyn as exu


def lagged_torque_Nm(t_s, cmd_Nm, T_k_Nm, t_k_s, tau_s, exp=math.exp):
    """The actual torque at t_s [N·m] of a motor commanded cmd_Nm at t_k_s, when its torque was T_k_Nm:
    T = cmd + (T_k - cmd)·exp(-(t - t_k)/tau)."""
    return cmd_Nm + (T_k_Nm - cmd_Nm) * exp(-(t_s - t_k_s) / tau_s)


class LaggedTorque:
    """First-order torque response to a piecewise-constant command, exact in time:
    T(t) = T_cmd + (T_k - T_cmd)·exp(-(t - t_k)/tau) since the last command at t_k.

    The law is :func:`lagged_torque_Nm`, recorded as an Exudyn *symbolic* load function
    (evaluated in C++); its three parameters are symbolic variables that ``command`` updates at
    each ECU sample.
    """

    _count = 0

    def __init__(self, tau_s: float, initial_Nm: float = 0.0):
        LaggedTorque._count += 1
        self.prefix = f"lag{LaggedTorque._count}_"        # unique per instance: variables are global
        self.tau = tau_s
        self.cmd = self.t_k_val = initial_Nm
        self.t_k = 0.0
        self._publish()

    def value(self, t: float) -> float:
        return lagged_torque_Nm(t, self.cmd, self.t_k_val, self.t_k, self.tau)

    def command(self, t: float, cmd_Nm: float) -> None:
        self.t_k_val = self.value(t)
        self.t_k = t
        self.cmd = cmd_Nm
        self._publish()

    def _publish(self) -> None:
        var = exu.symbolic.variables
        var.Set(self.prefix + "cmd", self.cmd)
        var.Set(self.prefix + "Tk", self.t_k_val)
        var.Set(self.prefix + "tk", self.t_k)

    def attach(self, mbs, load: int):
        """Install the symbolic load function on ``load``; returns it (keep it alive)."""
        from exudyn.advancedUtilities import CreateSymbolicUserFunction
        get, esym, pre, tau = exu.symbolic.variables.Get, exu.symbolic, self.prefix, self.tau

        def uf(mbs_, t, load_):
            return lagged_torque_Nm(t, get(pre + "cmd"), get(pre + "Tk"), get(pre + "tk"), tau, esym.exp)

        sym = CreateSymbolicUserFunction(mbs, uf, "loadUserFunction", load)
        mbs.SetLoadParameter(load, "loadUserFunction", sym)
        return sym
