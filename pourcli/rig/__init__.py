"""Rigs: the hardware (or its simulation) that a pour runs on."""

from pourcli.rig.base import Clock, PacedClock, Rig, RigFault, RigReading, VirtualClock, WallClock

__all__ = ["Clock", "PacedClock", "Rig", "RigFault", "RigReading", "VirtualClock", "WallClock"]
