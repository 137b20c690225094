"""Feed-forward torque split of the engine start (docs/model.md §7), pure functions.

Sign convention, stated once: every torque is the torque acting *on* a member
of the gear set, positive in the common positive rotation direction. So
``t_eng`` is the engine's torque on the carrier (negative while cranked) and
``t_ring_req`` is the load's torque on the ring (negative while the ring
drives the vehicle forward). With the lever relations

    w_S1 = i1·w_R + (1 - i1)·w_C,   w_S2 = i2·w_R + (1 - i2)·w_C

the rigid gear set's torque balances on ring and carrier give the basic
control (BC) law below, and inverted, the engine-torque estimator of the
torque-compensation control.

Each law here is a plain function on floats (and a :class:`Lever`), compiled in place with numba
(the ECU's sample, controllers/ecu_kernel.py, calls the compiled ones); ``HEVTWIN_PYTHON_ECU=1``
keeps them interpreted, the reference.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from bodies.config import CONFIG
from bodies.jit import kernel, pymax, pymin

# HEVTWIN_PYTHON_ECU=1: interpreted
COMPILED = CONFIG.compiled("ecu")
_jit = kernel(COMPILED)
_pymax, _pymin = _jit(pymax), _jit(pymin)


class Lever(NamedTuple):
    """What the controller knows of the plant: ratios and lumped inertias [kg m^2]."""
    i1: float
    i2: float
    i0: float
    j_engine_carrier: float   # I_Eng + I_C
    j_mg1: float              # I_S1 + I_MG1
    j_mg2: float              # I_S2 + I_MG2


@_jit
def scurve_alpha(x_s: float, a_1_s: float, b_rad_s2: float, c_s: float) -> float:
    """Demanded engine acceleration b / (1 + exp(-a·(x - c))) at time x since cranking began."""
    z = -a_1_s * (x_s - c_s)
    if z > 700.0:
        return 0.0
    return b_rad_s2 / (1.0 + math.exp(z))


@_jit
def scurve_speed(x_s: float, a_1_s: float, b_rad_s2: float, c_s: float) -> float:
    """The S-curve's target speed increase [rad/s] at time x since cranking began: the integral of
    :func:`scurve_alpha` from 0, (b/a)·(softplus(a·(x − c)) − softplus(−a·c))."""
    return b_rad_s2 / a_1_s * (_softplus(a_1_s * (x_s - c_s)) - _softplus(-a_1_s * c_s))


@_jit
def _softplus(z: float) -> float:
    """ln(1 + e^z) without overflow."""
    if z > 0.0:
        return z + math.log1p(math.exp(-z))
    return math.log1p(math.exp(z))


@_jit
def crank_speed_feedback(alpha_ff: float, target_speed_rad_s: float, speed_rad_s: float, gain_1_s: float,
                         alpha_mg1_limit: float) -> float:
    """Demanded crank acceleration [rad/s²] with speed feedback on the S-curve's target: the
    feed-forward alpha_ff plus gain·(target − measured). Anti-windup: a correction that asks for
    more never takes the demand past what MG1 can deliver (``alpha_mg1_limit``, the demand at
    which BC's MG1 torque reaches its envelope), nor below the feed-forward; a crank running
    ahead of its target is slowed without limit."""
    fb = gain_1_s * (target_speed_rad_s - speed_rad_s)
    if fb <= 0.0:
        return alpha_ff
    return _pymin(alpha_ff + fb, _pymax(alpha_ff, alpha_mg1_limit))


@_jit
def alpha_at_mg1_torque(t_mg1: float, t_ring_req: float, t_eng: float, alpha_wh: float, lv: Lever) -> float:
    """The demanded engine acceleration at which :func:`bc_torques` asks MG1 for exactly t_mg1
    [N·m] (BC's MG1 torque is affine in the demand)."""
    t0 = bc_torques(t_ring_req, t_eng, 0.0, alpha_wh, lv)[0]
    slope = -lv.i2 * lv.j_engine_carrier / (lv.i1 - lv.i2) + lv.j_mg1 * (1.0 - lv.i1)
    return (t_mg1 - t0) / slope


@_jit
def bc_torques(t_ring_req: float, t_eng: float, alpha_e_des: float, alpha_wh: float,
               lv: Lever) -> tuple[float, float]:
    """(T_MG1, T_MG2) [N·m] of the basic control law."""
    i1, i2 = lv.i1, lv.i2
    e = t_eng - lv.j_engine_carrier * alpha_e_des
    t1 = ((i2 - 1.0) * t_ring_req + i2 * e) / (i1 - i2) \
        + lv.j_mg1 * (lv.i0 * i1 * alpha_wh + (1.0 - i1) * alpha_e_des)
    t2 = ((i1 - 1.0) * t_ring_req + i1 * e) / (i2 - i1) \
        + lv.j_mg2 * (lv.i0 * i2 * alpha_wh + (1.0 - i2) * alpha_e_des)
    return t1, t2


@_jit
def estimate_engine_torque(alpha_mg1: float, alpha_mg2: float, t_mg1: float, t_mg2: float,
                           lv: Lever) -> float:
    """Engine torque on the carrier from measured motor accelerations and torques [N·m]."""
    i1, i2 = lv.i1, lv.i2
    alpha_c = (i2 * alpha_mg1 - i1 * alpha_mg2) / (i2 - i1)
    return (lv.j_engine_carrier * alpha_c
            + (t_mg1 - lv.j_mg1 * alpha_mg1) * (i1 - 1.0)
            + (t_mg2 - lv.j_mg2 * alpha_mg2) * (i2 - 1.0))


@_jit
def keep_ring_torque(t_mg1: float, t_mg2: float, t_mg1_max: float, lv: Lever) -> tuple[float, float]:
    """Ring-priority re-split when MG1 cannot deliver its BC torque: clip MG1 to ±t_mg1_max and
    move MG2 so that the ring still gets i1·T_MG1 + i2·T_MG2 (the inertia terms of the BC law
    stay as they were). Plain BC clips MG1 alone: the ring torque then takes the difference
    (i1 < 0: less MG1 torque means *more* drive at the ring) and MG2 keeps pushing against the
    carrier for a torque MG1 no longer balances. The re-split keeps the ring torque and leaves
    the carrier more cranking torque than plain clipping (still less than demanded)."""
    t1 = _pymax(-t_mg1_max, _pymin(t_mg1_max, t_mg1))
    return t1, t_mg2 - lv.i1 * (t1 - t_mg1) / lv.i2


@_jit
def ring_speed(w_mg1: float, w_mg2: float, lv: Lever) -> float:
    """Ring speed [rad/s] from the two sun (motor) speeds, the lever relations solved for w_R."""
    i1, i2 = lv.i1, lv.i2
    return ((1.0 - i2) * w_mg1 - (1.0 - i1) * w_mg2) / ((1.0 - i2) * i1 - (1.0 - i1) * i2)


@_jit
def active_damping_Nm(w_mg1: float, w_mg2: float, w_wheel: float, gain_Nm_s_rad: float, lv: Lever) -> float:
    """Anti-jerk damping as a correction of the ring demand [N·m, on the ring, the sign of
    ``t_ring_req``]: gain·(w_R − i0·w_wheel), the drive shaft's twist rate referred to the ring
    [rad/s] times a damping gain [N·m·s/rad]. While the ring runs ahead of the wheels the drive
    torque is eased, while it lags it is raised, so the motors act as a damper across the drive
    shaft (the shuffle mode) without changing the mean demand. Added to the ring demand, it goes
    through the BC split like the demand itself (with the engine stopped 0.243 of it on MG1 and
    0.757 on MG2, none at the carrier), and is clipped with it by the envelopes and the battery."""
    return gain_Nm_s_rad * (ring_speed(w_mg1, w_mg2, lv) - lv.i0 * w_wheel)


@_jit
def ev_torques(t_ring_req: float, lv: Lever) -> tuple[float, float]:
    """Stage 1 (carrier held by B1): MG2 alone drives the ring, T_R = -i2·T_MG2."""
    return 0.0, -t_ring_req / lv.i2
