"""The simulated rig: reduced-order physics of a tilting source container, its stream and a scale."""

from pourcli.rig.sim.film import LipFilm
from pourcli.rig.sim.geometry import TiltTables, critical_angle_deg, tilt_tables
from pourcli.rig.sim.granular import GrainPile
from pourcli.rig.sim.liquid import LiquidPool
from pourcli.rig.sim.motor import MotorSpec, SimMotor
from pourcli.rig.sim.rig import SimRig, SimRigConfig, SimTruth
from pourcli.rig.sim.scale import ScaleSpec, SimScale
from pourcli.rig.sim.stream import Stream

__all__ = [
    "GrainPile",
    "LipFilm",
    "LiquidPool",
    "MotorSpec",
    "ScaleSpec",
    "SimMotor",
    "SimRig",
    "SimRigConfig",
    "SimScale",
    "SimTruth",
    "Stream",
    "TiltTables",
    "critical_angle_deg",
    "tilt_tables",
]
