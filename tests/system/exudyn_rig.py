"""Tiny Exudyn test rigs: one or two rotors with a connector under a prescribed torque."""
import exudyn as exu
import numpy as np
from exudyn.itemInterface import (LoadCoordinate, MarkerNodeCoordinate, Node1D, NodePointGround,
                                  ObjectRotationalMass1D, SensorNode)

exu.config.suppressWarnings = True


class Rig:
    def __init__(self, inertias):
        self.SC = exu.SystemContainer()
        self.mbs = self.SC.AddSystem()
        self.nodes, self.markers = [], []
        for J in inertias:
            n = self.mbs.AddNode(Node1D(referenceCoordinates=[0.0], initialCoordinates=[0.0], initialVelocities=[0.0]))
            self.mbs.AddObject(ObjectRotationalMass1D(inertia=J, nodeNumber=n))
            self.nodes.append(n)
            self.markers.append(self.mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=n, coordinate=0)))
        g = self.mbs.AddNode(NodePointGround(referenceCoordinates=[0, 0, 0]))
        self.ground = self.mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=g, coordinate=0))

    def torque(self, k, fn):
        ld = self.mbs.AddLoad(LoadCoordinate(markerNumber=self.markers[k], load=0.0,
                                             loadUserFunction=lambda m, t, l: fn(t)))
        return ld

    def run(self, t_end, h=1e-4):
        sens = [self.mbs.AddSensor(SensorNode(nodeNumber=n, storeInternal=True,
                                              outputVariableType=exu.OutputVariableType.Coordinates))
                for n in self.nodes]
        sens_v = [self.mbs.AddSensor(SensorNode(nodeNumber=n, storeInternal=True,
                                                outputVariableType=exu.OutputVariableType.Coordinates_t))
                  for n in self.nodes]
        self.mbs.Assemble()
        ss = exu.SimulationSettings()
        ss.timeIntegration.numberOfSteps = int(round(t_end / h))
        ss.timeIntegration.endTime = t_end
        ss.timeIntegration.verboseMode = 0
        ss.timeIntegration.newton.relativeTolerance = 1e-6
        ss.solutionSettings.writeSolutionToFile = False
        ss.solutionSettings.sensorsWritePeriod = h
        exu.SolveDynamic(self.mbs, ss)
        t = self.mbs.GetSensorStoredData(sens[0])[:, 0]
        q = np.column_stack([self.mbs.GetSensorStoredData(s)[:, 1] for s in sens])
        w = np.column_stack([self.mbs.GetSensorStoredData(s)[:, 1] for s in sens_v])
        return t, q, w
