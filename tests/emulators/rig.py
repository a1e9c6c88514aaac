"""A whole emulated rig for the hardware tests: its rig.toml, and motor + scale coupled by a PouringWorld."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from emulators.dynamixel import DynamixelEmulator
from emulators.scale import MtSicsEmulator
from emulators.world import PouringWorld
from pourcli.rig.config import RigConfig, load_rig_config
from pourcli.task import PourTask

# The emulators share two cores with the driver's busy-wait and other engineers' jobs: allow late
# ticks that a real rig on its own machine would treat as an overrun fault.
LOOP_TOML = "[loop]\noverrun_ms = 500\n"


def rig_toml(folder: Path, motor_port: str, scale_port: str, *, protocol: int = 2, direction: int = 1,
             scale_protocol: str = "mt-sics", more: str = "") -> Path:
    """Write `folder/rig.toml` for emulated devices (a loaded VM may deschedule an emulator: generous latency)."""
    path = folder / "rig.toml"
    path.write_text(f"""# the lab's rig
[motor]
port = "{motor_port}"
baud = 1000000
protocol = {protocol}
direction = {direction}
sdk_latency_ms = 12.0  # a loaded VM can deschedule the emulator thread
retries = 4

[scale]
port = "{scale_port}"
protocol = "{scale_protocol}"

{more}""")
    return path


def write_config(folder: Path, motor: DynamixelEmulator, scale_port: str, scale_protocol: str, direction: int = 1,
                 calibration: str = "") -> RigConfig:
    """The loaded configuration of an emulated motor and scale, with the lenient overrun of LOOP_TOML."""
    return load_rig_config(rig_toml(folder, motor.port, scale_port, protocol=motor.protocol, direction=direction,
                                    scale_protocol=scale_protocol, more=LOOP_TOML + calibration))


@contextmanager
def emulated_rig(protocol: int, task: PourTask, folder: Path, initial_ml: float = 400.0) -> Iterator[tuple]:
    """(config, motor emulator, scale emulator, world) with an MT-SICS balance at 50 Hz."""
    with DynamixelEmulator(protocol=protocol, position_deg=200.0) as motor:
        direction = -1 if protocol == 1 else 1  # one rig mounted the other way round
        world = PouringWorld(motor, task.container, task.material, initial_ml, direction=direction)
        with MtSicsEmulator(world.scale_g, rate_hz=50) as scale:
            yield write_config(folder, motor, scale.port, "mt-sics", direction), motor, scale, world
