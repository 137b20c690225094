"""Read-only views of the crank-angle engine's state array (bodies/cylinder/state.py) for
diagnostics and tests: the per-cylinder rows as lists (firing-order index k), the last torque
split, and :meth:`StateViews.diagnostics` in cylinder order 1–4. A mixin of
:class:`bodies.engine_cylinder.CylinderEngine`."""
from __future__ import annotations

import numpy as np

from .kinematics import DEG, FIRING_ORDER, FOUR_PI, N_CYL, PI, piston_kinematics
from .state import _HBB, _HEX, _HIN, _M, _MBB, _MEX, _MIN, _OUT, _P, _PPEAK, _QC, _QCYC, _QW, _TK, _V, _W


class StateViews:
    # state rows as lists of floats, firing-order index k (read-only views for diagnostics and tests)
    def _row(self, i: int) -> list:
        r = self._st[i]
        return r.tolist() if isinstance(r, np.ndarray) else list(r)     # interpreted: lists

    @property
    def _m(self) -> list:
        return self._row(_M)

    @property
    def _T(self) -> list:
        return self._row(_TK)

    @property
    def _V(self) -> list:
        return self._row(_V)

    @property
    def _P(self) -> list:
        return self._row(_P)

    @property
    def _last(self) -> tuple:
        """T_P, T_I, T_F, T_ERT of the last evaluation."""
        return tuple(self._row(_OUT))

    @_last.setter
    def _last(self, value) -> None:
        out = self._st[_OUT]
        for i in range(4):
            out[i] = value[i]

    # -- diagnostics ------------------------------------------------------
    def _to_cyl_order(self, per_k):
        out = [None] * N_CYL
        for k, cyl in enumerate(FIRING_ORDER):
            out[cyl - 1] = per_k[k]
        return out

    def diagnostics(self) -> dict:
        """Present state and last torque split; per-cylinder lists are in cylinder order 1, 2, 3, 4."""
        phi1 = self.phi0_rad + self._theta
        phis = [(phi1 - k * PI) % FOUR_PI for k in range(N_CYL)]
        _, dx, _ = piston_kinematics(np.array(phis), self.r_m, self.lambda_s)
        row = self._row
        m, T_gas, P = row(_M), row(_TK), row(_P)
        TPk = [self.A_p_m2 * (P[k] - self.p_crankcase_Pa) * float(dx[k]) for k in range(N_CYL)]
        TP, TI, TF, T = self._last
        cyl = self._to_cyl_order
        return {
            "theta_rad": self._theta,
            "time_s": self._time,
            "cycle_angle_deg": cyl([p / DEG for p in phis]),
            "pressure_Pa": cyl(P),
            "temperature_K": cyl(T_gas),
            "mass_kg": cyl(m),
            "volume_m3": cyl(row(_V)),
            "peak_pressure_Pa": cyl(row(_PPEAK)),
            "peak_pressure_max_Pa": max(row(_PPEAK)),
            "T_P_cyl_Nm": cyl(TPk),
            "T_P_Nm": TP, "T_I_Nm": TI, "T_F_Nm": TF, "T_ERT_Nm": T,
            "fired": self.fired,
            "torque_demand_Nm": self.torque_demand_Nm,
            "n_combustions": self.n_combustions,
            "heat_per_cycle_J": cyl(row(_QCYC)),
            "intake_open": cyl([self._intake_open(p) for p in phis]),
            "work_J": cyl(row(_W)),
            "wall_heat_J": cyl(row(_QW)),
            "combustion_heat_J": cyl(row(_QC)),
            "enthalpy_in_intake_J": cyl(row(_HIN)),
            "enthalpy_in_exhaust_J": cyl(row(_HEX)),
            "enthalpy_in_blowby_J": cyl(row(_HBB)),
            "mass_in_intake_kg": cyl(row(_MIN)),
            "mass_in_exhaust_kg": cyl(row(_MEX)),
            "mass_in_blowby_kg": cyl(row(_MBB)),
            "internal_energy_J": cyl([m[k] * self.cv * T_gas[k] for k in range(N_CYL)]),
            "geometry": {"bore_m": self.bore_m, "stroke_m": self.stroke_m, "conrod_m": self.l_m,
                         "lambda": self.lambda_s, "compression_ratio": self.eps,
                         "swept_volume_m3": self.V_s_m3, "clearance_volume_m3": self.V_c_m3},
        }
