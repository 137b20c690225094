"""Motor torque limitation by the torque envelopes and the battery power limits.

No Exudyn. Runs in the ECU at every sample (1 kHz). The search is written once, in
``controllers/power_limit_kernel.py`` (compiled in place; interpreted under
``HEVTWIN_PYTHON_ECU=1``, the reference); :func:`limit_motor_torques` is its view for two
:class:`bodies.pmsm.PMSM` (checked inputs, named constraints).

Power coupling through the gear set (docs/model.md §1, §7)
-----------------------------------------------------
With ω_S1 = i1·ω_R + (1 − i1)·ω_C and ω_S2 = i2·ω_R + (1 − i2)·ω_C, the motor
torques T1 (on S1) and T2 (on S2) do the power

    T1·ω1 + T2·ω2 = D·ω_R + C·ω_C,
    D = i1·T1 + i2·T2              (drive torque delivered at the ring)
    C = (1 − i1)·T1 + (1 − i2)·T2  (torque delivered at the carrier: cranking)

so, with no gear-set inertia, the ring balances D against the load
(T_r_req = −D, the load's torque on the ring) and the carrier balances C
against the engine. With the engine stopped (C = 0) the split is
T1 = 0.243·D, T2 = 0.757·D (docs/model.md §7 check, tested).

The rule
--------
1. Envelope: each command is clipped to ±max_torque_Nm(ω, u_dc) of its motor.
2. Battery: if P1(T1) + P2(T2) (DC electrical power, motor + inverter losses
   included) lies outside [−charge_max_W, +discharge_max_W]:

   a. *Shift*: move (T1, T2) along (−i2, +i1)·C/(i2 − i1), the direction that
      keeps D fixed and changes only C, from C toward 0 -- at most the whole
      cranking (or, after ignition, engine-absorbing) torque is given up, never
      reversed -- and within both envelopes. The smallest such shift that
      meets the limit is found by a bracketed scalar solve.
   b. *Scale*: if the full shift is not enough (or the shift does not reduce
      the violation at all, e.g. stage 2 with C ≈ 0, or regenerative braking
      while cranking), both torques are then scaled toward zero by the
      largest factor k ∈ [0, 1] that meets the limit: D and C shrink together.

   Power is nonlinear in the torques (copper and inverter losses, field
   weakening), so each step is a bracketed root find on its scalar
   (false position with the Illinois modification -- bisection's guarantee
   with faster convergence); the returned point is always on the admissible
   side, within ``tol_W`` of the limit.

Why the ring torque is protected first. D is what the driver feels: a dip in
D while the engine is being started is a longitudinal jerk, the very index
(j_max, docs/model.md §8) the start is judged by, and a power-split ECU treats the
driver demand as the priority and the engine start as the deferrable task. C
only sets how fast the engine speeds up; sacrificing it makes the start slower
(t_start grows), which is the documented effect of a low discharge limit in
the study's sweep. The mechanical power moved by the shift is −ΔC·ω_C, so
while the engine turns forward (ω_C > 0, C > 0) reducing C is exactly what
lowers the discharge power; after ignition (C < 0, the motors absorbing
engine torque) moving C toward 0 lowers the charging power. When the shift
cannot help, only the scale is left, and then the ring torque must drop.

Which power is limited (``rule``)
---------------------------------
``"net"``        only the sum P1 + P2 (what the battery terminals physically
                 see) is held within the limits, as above.
``"per_motor"``  before the net rule, each motor's *own* electrical power is
                 held within [−charge_max_W, +discharge_max_W]: its torque is
                 scaled toward zero until it is (MG1 generating while the ring
                 turns it backwards meets the charge limit; MG2 motoring meets
                 the discharge limit). An ECU that cannot rely on the other
                 inverter's power arriving in the same instant (the motors'
                 torque responses differ, either inverter may trip) limits each
                 machine so that the battery survives the other's absence. It is
                 the rule under which a 15 kW charge limit slows the study's
                 start and a 25 kW one does not (docs/diagnosis.md); the net
                 bus power before ignition is a *discharge*, so under the net
                 rule a charge limit can hardly bind while cranking.

``info`` returned with the torques:
``active``       the battery limit if it was active ("charge_limit" /
                 "discharge_limit"), else the first active envelope
                 ("mg1_envelope" / "mg2_envelope"), else None;
``constraints``  all active constraints (tuple);
``P_W, P1_W, P2_W``  achieved electrical power (total, MG1, MG2) [W];
``ring_torque_Nm`` (D), ``carrier_torque_Nm`` (C) achieved; the commanded
                 ones as ``ring_torque_cmd_Nm`` / ``carrier_torque_cmd_Nm``
                 (after the envelope clip);
``shift``        fraction of C given up (0..1), ``scale`` k (1 = none);
``feasible``     False only if even zero torque violates the discharge limit
                 (idle losses above it): the torques are then 0;
``evaluations``  number of power evaluations (cost diagnostics).
"""
from __future__ import annotations

import math

import numpy as np

from . import power_limit_kernel as _kernel

I1_DEFAULT = -3.179     # docs/model.md §1: i1 = −r_R/r_S1
I2_DEFAULT = 2.342      # docs/model.md §1: i2 = +r_R/r_S2


def ring_torque_Nm(T1, T2, i1=I1_DEFAULT, i2=I2_DEFAULT):
    """Drive torque the motors deliver at the ring, D = i1·T1 + i2·T2 (= −T_r_req)."""
    return i1 * T1 + i2 * T2


def carrier_torque_Nm(T1, T2, i1=I1_DEFAULT, i2=I2_DEFAULT):
    """Torque the motors deliver at the carrier, C = (1 − i1)·T1 + (1 − i2)·T2 (> 0 cranks forward)."""
    return (1.0 - i1) * T1 + (1.0 - i2) * T2


def split_for(D, C, i1=I1_DEFAULT, i2=I2_DEFAULT):
    """Motor torques (T1, T2) that deliver ring torque D and carrier torque C."""
    det = i1 * (1.0 - i2) - i2 * (1.0 - i1)          # = i1 − i2
    return (D * (1.0 - i2) - C * i2) / det, (C * i1 - D * (1.0 - i1)) / det


def carrier_speed_rad_s(omega1, omega2, i1=I1_DEFAULT, i2=I2_DEFAULT):
    """Carrier speed from the two sun speeds (rigid kinematics), ω_C = (i2·ω1 − i1·ω2)/(i2 − i1)."""
    return (i2 * omega1 - i1 * omega2) / (i2 - i1)


RULES = ("per_motor", "net")


def limit_motor_torques(T1_cmd, T2_cmd, omega1, omega2, mg1, mg2, u_dc_V,
                        charge_max_W, discharge_max_W, i1=I1_DEFAULT, i2=I2_DEFAULT, *, tol_W=1.0,
                        rule="net"):
    """Limit (T1, T2) [N·m] by the motor envelopes, then by the battery power limits.

    omega1, omega2: MG1/MG2 rotor speeds [rad/s]; u_dc_V: present bus voltage;
    charge_max_W, discharge_max_W: positive magnitudes (Battery.power_limits_W()).
    Returns (T1, T2, info); see the module docstring for the rule and ``info``.
    """
    vals = (T1_cmd, T2_cmd, omega1, omega2, u_dc_V, charge_max_W, discharge_max_W, i1, i2, tol_W)
    for name, v in zip(("T1_cmd", "T2_cmd", "omega1", "omega2", "u_dc_V", "charge_max_W",
                        "discharge_max_W", "i1", "i2", "tol_W"), vals):
        if not math.isfinite(v):
            raise ValueError(f"limit_motor_torques: {name} must be finite, got {v!r}")
    if charge_max_W < 0.0 or discharge_max_W < 0.0:
        raise ValueError("limit_motor_torques: charge_max_W and discharge_max_W are magnitudes (>= 0)")
    if tol_W <= 0.0:
        raise ValueError("limit_motor_torques: tol_W must be positive")
    if rule not in RULES:
        raise ValueError(f"limit_motor_torques: rule {rule!r} is not one of {', '.join(RULES)}")
    return _search(T1_cmd, T2_cmd, omega1, omega2, mg1, mg2, u_dc_V, charge_max_W, discharge_max_W,
                   i1, i2, tol_W, rule)


_LIMIT_NAMES = (None, "discharge_limit", "charge_limit")


def _motor_args(name, mg, omega, u_dc_V):
    """(speed context [omega, we, psi2, id_env, t_max], loss parameters) of a PMSM for the search."""
    k = getattr(mg, "_k_loss", None)
    if k is None or getattr(mg, "_ctx", None) is None:
        raise ValueError(f"limit_motor_torques: {name} must be a bodies.pmsm.PMSM, got {type(mg).__name__}")
    c = mg._ctx(omega, u_dc_V)
    if not c.feasible:
        raise ValueError(f"limit_motor_torques: {name} at {omega:.4g} rad/s is beyond its field-weakening "
                         f"limit at u_dc = {u_dc_V:.4g} V")
    ka = mg.__dict__.get("_k_loss_array")
    if ka is None:
        ka = mg._k_loss_array = np.array(k, dtype=float)
    return _kernel.POINT.pack({"omega": c.omega, "we": c.we, "psi2": c.psi2, "id_env": c.id_env,
                               "t_max": c.t_max}), ka


def _search(T1_cmd, T2_cmd, omega1, omega2, mg1, mg2, u_dc_V, charge_max_W, discharge_max_W,
            i1, i2, tol_W, rule):
    """limit_motor_torques through controllers.power_limit_kernel.limit, its ``info`` by name."""
    a1 = _motor_args("mg1", mg1, omega1, u_dc_V)
    a2 = _motor_args("mg2", mg2, omega2, u_dc_V)
    per = rule == "per_motor"
    o = _kernel.limit(float(T1_cmd), float(T2_cmd), a1[0], a1[1], a2[0], a2[1], float(u_dc_V),
                      float(charge_max_W), float(discharge_max_W), float(i1), float(i2), float(tol_W), per)
    r = _kernel.RESULT.view(o)
    T1, T2, P1, P2, D0, C0, shift, scale = r.T1, r.T2, r.P1, r.P2, r.D0, r.C0, r.shift, r.scale
    feas, evals, lim, pm1, pm2, env1, env2 = (r.feasible, r.evaluations, r.limit, r.mg1_limit, r.mg2_limit,
                                              r.mg1_envelope, r.mg2_envelope)
    per_motor = [f"mg{k}_{_LIMIT_NAMES[int(a)]}" for k, a in ((1, pm1), (2, pm2)) if a]
    constraints = per_motor + [n for n, e in (("mg1_envelope", env1), ("mg2_envelope", env2)) if e]
    if lim:
        constraints.insert(0, _LIMIT_NAMES[int(lim)])
    info = {"active": constraints[0] if constraints else None, "constraints": tuple(constraints),
            "P_W": P1 + P2, "P1_W": P1, "P2_W": P2,
            "ring_torque_Nm": ring_torque_Nm(T1, T2, i1, i2), "carrier_torque_Nm": carrier_torque_Nm(T1, T2, i1, i2),
            "ring_torque_cmd_Nm": D0, "carrier_torque_cmd_Nm": C0,
            "shift": shift, "scale": scale, "feasible": feas != 0.0, "evaluations": int(evals),
            "per_motor": tuple(per_motor)}
    return T1, T2, info
