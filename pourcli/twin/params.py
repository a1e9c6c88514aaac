"""The parameters a twin identifies, and how they map onto the simulated rig's construction.

Each field replaces one default of the simulator: the container's lip discharge coefficient
(`Container.lip_cd`), the liquid's capillary hold-back (the capillary length, set through the
material's surface tension), the drop height (the stream's fall time), the motor's velocity lag
(`MotorSpec.lag_s`), and the scale: platform dynamics, nonlinearity and noise (`ScaleSpec`), plus
the pure delay and the sample rate of the reading (applied by `TwinRig.read`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

from pourcli.containers import Container, Material
from pourcli.rig.sim.geometry import G_MM_S2
from pourcli.rig.sim.rig import SimRigConfig
from pourcli.task import PourTask

PHYSICS_RATE_HZ = 1000.0  # the simulator's substep rate, at which its scale is sampled


@dataclass(frozen=True)
class TwinParams:
    lip_cd: float  # weir discharge coefficient of the lip
    capillary_mm: float  # head the liquid holds above the lip before it spills
    drop_mm: float  # lip to receiver: the stream's fall time sqrt(2 dz / g)
    motor_lag_s: float  # first-order lag of the motor's velocity behind the command
    scale_natural_hz: float  # platform (or the balance's filter): second-order response
    scale_damping: float
    scale_delay_s: float  # pure delay of the reading (filtering, transmission)
    scale_rate_hz: float  # readings per second
    scale_nonlinearity: float  # y = x (1 + n x / full scale)
    scale_noise_g: float  # white noise, 1 sigma

    @classmethod
    def defaults(cls, container: Container, material: Material) -> TwinParams:
        """The default simulator's values for this container and material."""
        config = SimRigConfig()
        return cls(
            lip_cd=container.lip_cd,
            capillary_mm=material.capillary_length_mm,
            drop_mm=config.drop_mm,
            motor_lag_s=config.motor.lag_s,
            scale_natural_hz=config.scale.natural_hz,
            scale_damping=config.scale.damping,
            scale_delay_s=0.0,
            scale_rate_hz=PHYSICS_RATE_HZ,
            scale_nonlinearity=config.scale.nonlinearity,
            scale_noise_g=config.scale.noise_g,
        )

    @property
    def fall_time_s(self) -> float:
        return math.sqrt(2.0 * self.drop_mm / G_MM_S2)

    def task(self, task: PourTask) -> PourTask:
        """The task with the container and material this twin's rig has."""
        container = replace(task.container, lip_cd=self.lip_cd)
        return replace(task, container=container, material=self.material(task.material))

    def material(self, material: Material) -> Material:
        # capillary length l = sqrt(sigma / (rho g)): the surface tension that gives l.
        rho_kg_m3 = 1000.0 * material.density_g_per_ml
        sigma = (self.capillary_mm / 1000.0) ** 2 * rho_kg_m3 * (G_MM_S2 / 1000.0)
        return replace(material, surface_tension_N_m=sigma)

    def rig_config(self, *, tare_g: float | None = None, noise: bool = True) -> SimRigConfig:
        """The `SimRigConfig` of this twin (`tare_g` fixes the empty receiver; `noise=False`: a clean scale)."""
        base = SimRigConfig()
        scale = replace(
            base.scale,
            natural_hz=self.scale_natural_hz,
            damping=self.scale_damping,
            nonlinearity=self.scale_nonlinearity,
            noise_g=self.scale_noise_g if noise else 0.0,
        )
        if not noise:
            scale = replace(scale, drift_g_s=0.0, drift_walk_g_sqrt_s=0.0, resolution_g=1e-9)
        return replace(
            base,
            drop_mm=self.drop_mm,
            motor=replace(base.motor, lag_s=self.motor_lag_s),
            scale=scale,
            tare_range_g=(tare_g, tare_g) if tare_g is not None else base.tare_range_g,
        )

    def to_json(self) -> dict[str, float]:
        return {k: round(v, 6) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, raw: dict) -> TwinParams:
        names = {f.name for f in fields(cls)}
        missing = names - set(raw)
        if missing:
            raise ValueError(f"missing parameters: {', '.join(sorted(missing))}")
        return cls(**{k: float(raw[k]) for k in names})
