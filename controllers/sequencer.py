"""Mode sequence of the engine start (docs/model.md §7).

    1 EV       B1 locked, MG2 drives
    2 RELEASE  B1 pressure released, the motors hold the engine still
    3 CRANK    B1 open (pressure at or below its return-spring pressure):
               MG1 cranks the engine along the S-curve, MG2 holds the ring
    4 ECVT     engine speed reached the ignition speed: cylinders fired

The sequencer sees only measured signals and its own clock; it records the
times at which each stage began.
"""
from __future__ import annotations

EV, RELEASE, CRANK, ECVT = 1, 2, 3, 4
TIME_EPS_S = 1e-7   # sample times are sums of solver steps: compare clock times with this slack
STAGE_NAMES = {EV: "EV", RELEASE: "B1 release", CRANK: "cranking", ECVT: "ECVT"}


class Sequencer:
    def __init__(self, release_time_s: float, brake_open_pressure_Pa: float, ignition_speed_rad_s: float):
        self.release_time_s = release_time_s
        self.brake_open_pressure_Pa = brake_open_pressure_Pa
        self.ignition_speed_rad_s = ignition_speed_rad_s
        self.stage = EV
        self.stage_start_s = {EV: 0.0}

    def update(self, t_s: float, brake_pressure_Pa: float, engine_speed_rad_s: float) -> int:
        """Advance the stage from this sample's measurements; returns the present stage."""
        if self.stage == EV and t_s >= self.release_time_s - TIME_EPS_S:
            self._enter(RELEASE, t_s)
        if self.stage == RELEASE and brake_pressure_Pa <= self.brake_open_pressure_Pa:
            self._enter(CRANK, t_s)
        if self.stage == CRANK and engine_speed_rad_s >= self.ignition_speed_rad_s:
            self._enter(ECVT, t_s)
        return self.stage

    def _enter(self, stage: int, t_s: float) -> None:
        self.stage = stage
        self.stage_start_s[stage] = t_s
