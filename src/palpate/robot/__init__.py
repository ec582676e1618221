"""Robots for palpation: the CRTK ``Robot`` protocol, a simulated dVRK, the dVRK adapter
over ROS 1 (``dvrk://PSM1``, imported only when used), safety limits and routines."""

from palpate.robot.interface import Command, MoveHandle, OperatingState, Pose, Robot, open_robot
from palpate.robot.safety import PalpationController, SafeStop, SafetyLimits, Sample, slide_points
from palpate.robot.sensing import ProbeReading, Sensor, SimulatedProbe, TissuePlane
from palpate.robot.sim import Faults, SimulatedRobot

__all__ = [
    "Robot",
    "MoveHandle",
    "OperatingState",
    "Pose",
    "Command",
    "open_robot",
    "SimulatedRobot",
    "Faults",
    "SafetyLimits",
    "PalpationController",
    "SafeStop",
    "Sample",
    "slide_points",
    "TissuePlane",
    "Sensor",
    "ProbeReading",
    "SimulatedProbe",
]
