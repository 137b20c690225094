"""Mode sequence of the engine start (docs/model.md §7).

    1 EV       B1 locked, MG2 drives
    2 RELEASE  B1 pressure released, the motors hold the engine still
    3 CRANK    B1 open (pressure at or below its return-spring pressure):
               MG1 cranks the engine along the S-curve, MG2 holds the ring
    4 ECVT     engine speed reached the ignition speed: cylinders fired

The sequencer sees only measured signals and its own clock. :func:`next_stage` is the law, a
plain function compiled in place (``HEVTWIN_PYTHON_ECU=1`` keeps it interpreted); the ECU
(controllers/ecu_kernel.py) holds the stage and the times at which each stage began.
"""
from __future__ import annotations

from bodies.config import CONFIG
from bodies.jit import kernel

# HEVTWIN_PYTHON_ECU=1: interpreted
COMPILED = CONFIG.compiled("ecu")

EV, RELEASE, CRANK, ECVT = 1, 2, 3, 4
TIME_EPS_S = 1e-7   # sample times are sums of solver steps: compare clock times with this slack
STAGE_NAMES = {EV: "EV", RELEASE: "B1 release", CRANK: "cranking", ECVT: "ECVT"}


@kernel(COMPILED)
def next_stage(stage: int, t_s: float, release_time_s: float, brake_pressure_Pa: float,
               brake_open_pressure_Pa: float, engine_speed_rad_s: float, ignition_speed_rad_s: float) -> int:
    """The stage after this sample's measurements (several stages may pass in one sample; each one
    passed began at t_s)."""
    if stage == EV and t_s >= release_time_s - TIME_EPS_S:
        stage = RELEASE
    if stage == RELEASE and brake_pressure_Pa <= brake_open_pressure_Pa:
        stage = CRANK
    if stage == CRANK and engine_speed_rad_s >= ignition_speed_rad_s:
        stage = ECVT
    return stage
