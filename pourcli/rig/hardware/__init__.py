"""The real rig: a Dynamixel MX-64 (Protocol 1.0 or 2.0) and a serial scale (MT-SICS or a line stream).

Core logic reaches hardware only through `HardwareRig` and `HandHeldRig` (the `Rig` protocol) and the angle
sources.
"""

from pourcli.rig.hardware.angle import DynamixelAngleSource, SerialImuAngleSource, open_angle_source
from pourcli.rig.hardware.handheld import HandHeldRig
from pourcli.rig.hardware.ports import PortInfo, list_serial_ports
from pourcli.rig.hardware.rig import HardwareRig

__all__ = [
    "DynamixelAngleSource",
    "HandHeldRig",
    "HardwareRig",
    "PortInfo",
    "SerialImuAngleSource",
    "list_serial_ports",
    "open_angle_source",
]
