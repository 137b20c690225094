"""Exudyn assembly of the driveline: rotors, connectors, loads and sensors.

Thin wiring around the physics in ``bodies/``: every body is a Node1D with an
ObjectRotationalMass1D; the 12 linear meshes are one fused ObjectGenericODE2
(constant k·g·gᵀ and c·g·gᵀ matrices, evaluated in C++); shafts are
CoordinateSpringDampers; the TDS and the brakes are CoordinateSpringDamperExt
items (bristle friction, limit stops); engine, motor and road torques are
LoadCoordinate items with load user functions; the mean engine's torque is a symbolic
spring-damper force to ground (a function of time and crank speed, evaluated in C++).
"""
from __future__ import annotations

import exudyn as exu
import numpy as np
from exudyn.itemInterface import (CoordinateSpringDamper, LoadCoordinate, MarkerNodeCoordinate,
                                  Node1D, NodePointGround,
                                  ObjectRotationalMass1D, SensorLoad, SensorNode)

from bodies import brake, gearset, tds, vehicle
from bodies.brake import HydraulicPressure
from bodies.motor_lag import LaggedTorque
from bodies.layout import DOFS, INDEX

from .parameters import PlantParams
from .symbolic_loads import LinearInStep, MeanEngineTorque, Namespace, StepConstant, add_state_torque

_POS, _VEL = exu.OutputVariableType.Coordinates, exu.OutputVariableType.Coordinates_t


class ExudynPlant:
    """The mechanical plant in Exudyn. Inputs: engine object, motor torques, brake command."""

    def __init__(self, p: PlantParams, engine, mg1_lag_s: float, mg2_lag_s: float,
                 q0: np.ndarray, v0: np.ndarray, t_mg: tuple[float, float], b1_pressure_Pa: float,
                 fuse_meshes: bool = True, engine_coupling: str = "implicit", engine_substep_deg: float = 0.0):
        self.p = p
        self.engine = engine
        exu.config.suppressWarnings = True      # Exudyn's per-step warnings on Python user functions
        self.names = Namespace()                # this system's symbolic variables
        self.SC = exu.SystemContainer()
        mbs = self.mbs = self.SC.AddSystem()
        self.nodes, self.markers = [], []
        for i, name in enumerate(DOFS):
            n = mbs.AddNode(Node1D(referenceCoordinates=[0.0], initialCoordinates=[float(q0[i])],
                                   initialVelocities=[float(v0[i])]))
            mbs.AddObject(ObjectRotationalMass1D(inertia=float(p.inertia[i]), nodeNumber=n,
                                                 ))
            self.nodes.append(n)
            self.markers.append(mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=n, coordinate=0)))
        n_ground = mbs.AddNode(NodePointGround(referenceCoordinates=[0, 0, 0]))
        m_ground = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=n_ground, coordinate=0))
        M = self.markers

        self.mesh_objects = gearset.add_meshes_to_exudyn(mbs, self.nodes, p.meshes, fuse=fuse_meshes)
        for s in p.springs:  # force k·(q_j - q_i): +f on q_i, -f on q_j
            mbs.AddObject(CoordinateSpringDamper(markerNumbers=[M[s.i], M[s.j]], stiffness=s.k,
                                                 damping=s.c))
        self.tds_objects = tds.add_to_exudyn(mbs, M[INDEX["engine"]], M[INDEX["carrier"]], p.tds)
        self.b1 = brake.add_to_exudyn(mbs, m_ground, M[INDEX["carrier"]], p.brake, b1_pressure_Pa)
        self.b2 = brake.add_to_exudyn(mbs, m_ground, M[INDEX["sun1"]], p.brake, 0.0)
        self.b1_pressure = HydraulicPressure(p.brake, b1_pressure_Pa)
        self._b1_open = b1_pressure_Pa <= p.brake["return_spring_pressure_Pa"]

        # loads (user functions)
        self.mg1 = LaggedTorque(mg1_lag_s, t_mg[0])
        self.mg2 = LaggedTorque(mg2_lag_s, t_mg[1])
        self.road_torque = vehicle.RoadLoad(p.vehicle, p.i0, p.grade_rad, active=p.road_load)

        # Engine torque. The crank-angle-resolved engine advances its gas states once per
        # solver step (pre-step; in sub-steps of at most engine_substep_deg of crank) and its
        # ripple torque enters as a symbolic load function, linear in time across the step
        # between the torque at the step's start and the predicted torque at its end
        # (``update_engine_load``; generalized-alpha evaluates loads at the step's end, so the
        # end value is what acts). The mean-value engine has no ripple: its torque is an analytic
        # function of time and crank speed (bodies.engine_mean.net_torque_Nm), by default recorded
        # as a symbolic spring-damper force to ground that the solver evaluates at every Newton
        # iterate ("implicit": no per-step Python; its parameters change only at firing); with
        # "explicit" its value at the step's end from the speed at its start is set per step.
        self.engine_ripple = LinearInStep(self.names("ripple_"), initial_Nm=0.0) if engine.RIPPLE else None
        self._engine_t_end = None
        self._engine_updater = None
        self.mean_torque = None          # the mean engine's implicit torque item (_add_mean_engine)
        self.engine_torque_Nm = 0.0      # engine torque at the end of the present step (outputs)
        if engine_coupling not in ("implicit", "explicit"):
            raise ValueError(f"engine_coupling must be 'implicit' or 'explicit', got {engine_coupling!r}")
        # Implicit coupling (crank-angle engine): the torque's dependence on the crank's own motion
        # within the step, T1 + K·(theta - theta_1) + D·(omega - omega_1) about the predicted end
        # point (theta_1 = theta + omega·h, omega_1 = omega) with K, D from the gas step, enters as a
        # spring-damper to ground whose symbolic force the pre-step parametrises: the solver's
        # Newton iteration then sees the gas spring near TDC instead of its value extrapolated
        # over the step. T1 stays the load (LinearInStep); the item adds the correction only.
        self.engine_implicit = self.engine_ripple is not None and engine_coupling == "implicit"
        self.engine_mean_implicit = self.engine_ripple is None and engine_coupling == "implicit"
        self.engine_substep_deg = float(engine_substep_deg)

        self.loads = {
            "mg1": mbs.AddLoad(LoadCoordinate(markerNumber=M[INDEX["mg1"]], load=0.0)),
            "mg2": mbs.AddLoad(LoadCoordinate(markerNumber=M[INDEX["mg2"]], load=0.0)),
            "engine": mbs.AddLoad(LoadCoordinate(markerNumber=M[INDEX["engine"]], load=0.0)),
            # road load: slow (varies < 0.1 %/ms): its value at each ECU sample, held (a symbolic
            # load of one variable; cheaper than a force item the solver evaluates every iterate)
            "road": mbs.AddLoad(LoadCoordinate(markerNumber=M[INDEX["vehicle"]], load=0.0)),
        }
        self._symbolic = [self.mg1.attach(mbs, self.loads["mg1"]), self.mg2.attach(mbs, self.loads["mg2"])]
        self.engine_correction = None
        if self.engine_ripple is not None:
            self._symbolic.append(self.engine_ripple.attach(mbs, self.loads["engine"]))
        elif self.engine_mean_implicit:         # the load stays 0: the torque is the item's force
            self.engine_correction, sym = self._add_mean_engine(m_ground, M[INDEX["engine"]])
            self._symbolic.append(sym)
        else:
            self.engine_const = StepConstant(self.names("engine_T"), 0.0)
            self._symbolic.append(self.engine_const.attach(mbs, self.loads["engine"]))
        if self.engine_implicit:
            self.engine_correction, sym = self._add_engine_correction(m_ground, M[INDEX["engine"]])
            self._symbolic.append(sym)
        self.road_const = StepConstant(self.names("road_T"), self.road_torque(float(v0[INDEX["vehicle"]])))
        self._symbolic.append(self.road_const.attach(mbs, self.loads["road"]))
        self._n_vehicle = self.nodes[INDEX["vehicle"]]
        self._node_of = {name: self.nodes[INDEX[name]] for name in DOFS}

    def _add_engine_correction(self, m_ground: int, m_engine: int):
        """The implicit part of the engine torque: K·(q - theta_1) + D·(q_t - omega_1) on the crank
        (:func:`add_state_torque`), its four parameters symbolic variables (``engine_load_updater``
        sets them every step)."""
        self.engine_lin_prefix = pre = self.names("elin_")
        var = exu.symbolic.variables
        for k in ("K", "D", "th", "w"):
            var.Set(pre + k, 0.0)
        get = var.Get
        return add_state_torque(self.mbs, m_ground, m_engine, lambda t, q, w: (
            get(pre + "K") * (q - get(pre + "th")) + get(pre + "D") * (w - get(pre + "w"))))

    def _add_mean_engine(self, m_ground: int, m_engine: int):
        """The mean engine's torque as a speed force item on the crank (:class:`MeanEngineTorque`)."""
        self.mean_torque = MeanEngineTorque(self.mbs, m_ground, m_engine, self.engine, self.names("emean_"))
        return self.mean_torque.obj, self.mean_torque.sym

    def engine_torque(self, t: float) -> float:
        """The engine torque at time t for the outputs (the mean engine's at the present crank
        speed; the crank-angle engine's load at the end of the present step)."""
        if self.engine_mean_implicit:
            return self.engine.torque_value(t, self.speed("engine"))
        return self.engine_torque_Nm

    # --- sensors -----------------------------------------------------------------------------
    def add_sensors(self, full: bool = False) -> dict:
        """Sensors of the output time series; ``full`` adds every angle and the Ext connector
        torques (for energy bookkeeping)."""
        mbs = self.mbs
        s = {}
        if full:
            from exudyn.itemInterface import SensorObject
            for name in DOFS:
                s[f"q_{name}"] = mbs.AddSensor(SensorNode(nodeNumber=self.nodes[INDEX[name]], storeInternal=True,
                                                          outputVariableType=exu.OutputVariableType.Coordinates))
            for k, obj in enumerate(self.tds_objects + [self.b1, self.b2]):
                s[f"f_ext{k}"] = mbs.AddSensor(SensorObject(objectNumber=obj, storeInternal=True,
                                                            outputVariableType=exu.OutputVariableType.Force))
        for name in DOFS:
            s[f"w_{name}"] = mbs.AddSensor(SensorNode(nodeNumber=self.nodes[INDEX[name]], storeInternal=True,
                                                      outputVariableType=exu.OutputVariableType.Coordinates_t))
        for name in ("engine", "vehicle", "carrier", "ring"):
            if f"q_{name}" in s:
                continue
            s[f"q_{name}"] = mbs.AddSensor(SensorNode(nodeNumber=self.nodes[INDEX[name]], storeInternal=True,
                                                      outputVariableType=exu.OutputVariableType.Coordinates))
        s["a_vehicle"] = mbs.AddSensor(SensorNode(nodeNumber=self.nodes[INDEX["vehicle"]], storeInternal=True,
                                                  outputVariableType=exu.OutputVariableType.Coordinates_tt))
        for name, ld in self.loads.items():
            s[f"T_{name}"] = mbs.AddSensor(SensorLoad(loadNumber=ld, storeInternal=True))
        if self.engine_correction is not None:      # T_engine = load - item force (twin.recorder.collect_series)
            from exudyn.itemInterface import SensorObject
            s["f_engine_correction"] = mbs.AddSensor(SensorObject(
                objectNumber=self.engine_correction, storeInternal=True,
                outputVariableType=exu.OutputVariableType.Force))
        return s

    # --- runtime access ------------------------------------------------------------------------
    def speed(self, name: str) -> float:
        return self.mbs.GetNodeOutput(self._node_of[name], _VEL)

    def update_engine_load(self, t: float, h: float, w_e: float) -> None:
        """Engine torque for the step [t, t + h] (t its start: the state's time; called from the
        pre-step with the crank speed): :meth:`engine_load_updater`'s function, built once."""
        if self._engine_updater is None:
            self._engine_updater = self.engine_load_updater() or (lambda t, h, w_e: None)
        self._engine_updater(t, h, w_e)

    def engine_load_updater(self):
        """:meth:`update_engine_load` specialised to this plant's engine, with the bound methods,
        node index and variable names looked up once (the pre-step calls it every solver step;
        the same operations in the same order, bit-identical)."""
        mbs, n = self.mbs, self.nodes[INDEX["engine"]]
        engine = self.engine
        if self.engine_mean_implicit:
            return None             # nothing per step: the torque is evaluated by the solver
        if self.engine_ripple is None:
            torque_at, var_set, name = engine.torque_at, exu.symbolic.variables.Set, self.engine_const.name

            def update_mean(t: float, h: float, w_e: float) -> None:
                T = self.engine_torque_Nm = torque_at(t + h, w_e)
                var_set(name, T)
            return update_mean
        get_node = mbs.GetNodeOutput
        if self.engine_substep_deg > 0.0:
            step = engine.substep_stepper(self.engine_substep_deg)
        else:
            step = engine.float_stepper()
        ripple, var_set = self.engine_ripple, exu.symbolic.variables.Set
        k_t0, k_T0, k_T1 = ripple.keys              # LinearInStep's variables, set here without a call

        def update_ripple(t: float, h: float, w_e: float) -> float:
            th = get_node(n, _POS)
            t_start = self._engine_t_end
            if t_start is None:
                t_start = engine.torque(th, w_e)
            T = self._engine_t_end = self.engine_torque_Nm = step(th, w_e, h)
            if h != ripple.h:
                ripple.set_step(h)
            var_set(k_t0, t)
            var_set(k_T0, t_start)
            var_set(k_T1, T)
            return th

        if not self.engine_implicit:
            return update_ripple
        der = engine.linearisation_view()
        lp = self.engine_lin_prefix
        k_K, k_D, k_th, k_w = lp + "K", lp + "D", lp + "th", lp + "w"

        def update_implicit(t: float, h: float, w_e: float) -> None:
            """update_ripple, then the linearisation about the step's predicted end point."""
            th = update_ripple(t, h, w_e)
            var_set(k_K, der[0])
            var_set(k_D, der[1])
            var_set(k_th, th + w_e * h)
            var_set(k_w, w_e)
        return update_implicit

    def release(self) -> None:
        """Drop the user functions and the system: they refer back to Python objects that refer
        to this system (a cycle through C++ that the garbage collector cannot break)."""
        mbs = self.mbs
        mbs.SetPreStepUserFunction(0)
        if self.mean_torque is not None:
            self.mean_torque.detach()
        for ld in self.loads.values():
            mbs.SetLoadParameter(ld, "loadUserFunction", 0)
        self._symbolic = []
        self.SC.Reset()
        self.names.release()

    def update_brake(self, t: float) -> None:
        """Advance the B1 line pressure; push new capacities to Exudyn only when they change."""
        if self.b1_pressure.advance(t):
            self.push_brake()

    def push_brake(self) -> None:
        """The B1 item's capacities for the line pressure just advanced (none while it stays open)."""
        open_now = self.b1_pressure.value <= self.p.brake["return_spring_pressure_Pa"]
        if not (open_now and self._b1_open):
            brake.set_pressure(self.mbs, self.b1, self.b1_pressure.value, self.p.brake)
        self._b1_open = open_now

    def brake_torque(self) -> float:
        """Torque of B1 on the carrier [N·m] (Exudyn force f acts -f on the ground side)."""
        return -self.mbs.GetObjectOutput(self.b1, exu.OutputVariableType.Force)
