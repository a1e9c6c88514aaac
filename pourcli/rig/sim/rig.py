"""`SimRig`: the embedded default rig, a motor, a source container, a stream and a scale in software.

Physics is integrated lazily up to `clock.now()` whenever the rig is read or commanded, in fixed
fluid steps (`fluid_step_s`, 1/240 s: four per 60 Hz tick) with integration that is exact or
implicit where the dynamics are stiff (the slosh mode, the glugging neck, the lip film), so the
result hardly depends on the step. With a `VirtualClock` the pour loop runs as fast as the CPU
allows; with a `PacedClock` the identical loop runs in real time.

Each step: the motor moves; the source (liquid pool or grain pile) sheds what is above its lip;
liquids pass through the lip film; the stream carries parcels down to the receiver. The scale
senses, once per raw sample (`substep_s`, 1 kHz), tare + received mass + stream impact (+ anything
`place_on_scale` put there), interpolated between steps, plus the splash of the stream hitting the
receiver: seeded force noise of `SPLASH_FRACTION` of the impact force (zero without a stream). Mass
is conserved exactly: initial = source + film + in flight + received + spilled (tilting back past
upright pours over the far rim, onto the floor).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pourcli.rig.base import Clock, PacedClock, RigFault, RigReading, VirtualClock
from pourcli.rig.sim.film import LipFilm
from pourcli.rig.sim.geometry import tilt_tables
from pourcli.rig.sim.granular import GrainPile
from pourcli.rig.sim.liquid import LiquidPool
from pourcli.rig.sim.motor import MotorSpec, SimMotor
from pourcli.rig.sim.scale import DEFAULT_SCALE_CLASS, SCALE_CLASSES, ScaleSpec, SimScale, scale_spec
from pourcli.rig.sim.stream import Stream
from pourcli.task import PourTask

G_M_S2 = 9.81
# Splash: an impinging, breaking stream's force fluctuates by a fair part of its mean (1 sigma per
# raw sample); the platform's own dynamics then low-pass it.
SPLASH_FRACTION = 0.5
SPLASH_BLOCK = 4096
MIN_SPLASH_G = 0.01  # below this impact force (a drip) there is no splash


@dataclass(frozen=True)
class SimRigConfig:
    substep_s: float = 0.001  # raw scale sample period: the load is handed to the scale at this rate
    fluid_step_s: float = 1.0 / 240.0  # physics step (four per 60 Hz tick)
    surface_dynamics: bool = True  # False: the liquid surface re-levels instantly (quasi-static)
    surface_factors: tuple[float, float] = (1.0, 1.0)  # slosh mode frequency and damping x these (a twin's)
    drop_mm: float = 110.0  # lip to receiver: ~0.15 s of fall
    tare_range_g: tuple[float, float] = (150.0, 250.0)  # the empty receiving container, drawn per seed
    motor: MotorSpec = field(default_factory=MotorSpec)
    scale: ScaleSpec = SCALE_CLASSES[DEFAULT_SCALE_CLASS]  # `SimRig(scale=...)` picks a class by name


@dataclass(frozen=True)
class SimTruth:
    """Ground truth at one instant (grams, degrees, seconds)."""

    t_s: float
    angle_deg: float  # true angle (the reading is encoder-quantized)
    omega_deg_s: float  # true velocity
    source_g: float  # material still in the source container (not counting the lip film)
    received_g: float  # landed in the receiving container
    in_flight_g: float
    film_g: float  # on the rim and outer lip, still to drip
    spilled_g: float  # poured over the far rim (tilted back past upright)
    head_mm: float  # surface height above the lowest lip point (0 while below it)
    surface_tilt_deg: float  # liquids: tilt of the surface in the container frame (= angle when at rest)
    flow_g_s: float  # leaving over the lip now
    flowing: bool
    load_g: float  # true mean load on the scale (tare + received + impact + placed masses; no splash)
    gauge_pa: float  # bottle headspace pressure relative to the atmosphere (0 when vented)
    surface_slope_deg: float  # grains: slope of the pile surface to the horizontal (0 for liquids)


class SimRig:
    """A simulated pouring rig implementing the `Rig` protocol."""

    kind = "sim"

    def __init__(
        self,
        task: PourTask,
        *,
        seed: int = 0,
        realtime: bool = False,
        calibration: Callable[[np.ndarray], np.ndarray] | None = None,
        config: SimRigConfig | None = None,
        scale: str | None = None,
    ) -> None:
        """`scale`: a class of `SCALE_CLASSES` by name (UnknownScaleClass otherwise); None: `config.scale`."""
        self.task = task
        self.config = config or SimRigConfig()
        scale_kind = self.config.scale if scale is None else scale_spec(scale)
        self.scale_class = scale_kind.name
        self.clock: Clock = PacedClock() if realtime else VirtualClock()
        self._calibration = calibration
        material, container = task.material, task.container
        if not task.initial_g > 0.0:
            raise ValueError(f"initial amount must be positive, got {task.initial_g:g} g")
        volume_ml = task.initial_g / material.density_g_per_ml
        capacity = tilt_tables(container).capacity_ml
        if volume_ml > capacity:
            raise ValueError(
                f"{material.from_grams(task.initial_g):g} {material.unit} of {material.id} "
                f"({volume_ml:.0f} mL) does not fit the {container.id} ({capacity:.0f} mL)"
            )
        self._density = material.density_g_per_ml
        self._source: LiquidPool | GrainPile = (
            GrainPile(container, material, volume_ml) if material.is_granular
            else LiquidPool(container, material, volume_ml, slosh=self.config.surface_dynamics,
                            surface_factors=self.config.surface_factors)
        )
        self._film = None if material.is_granular else LipFilm(container, material)
        self._stream = Stream(self.config.drop_mm)
        self._motor = SimMotor(self.config.motor)
        seeds = np.random.SeedSequence(seed).spawn(3)
        setup_rng = np.random.default_rng(seeds[0])
        self._load_g = float(setup_rng.uniform(*self.config.tare_range_g))  # tare + placed masses
        self._received_g = 0.0
        self._spilled_g = 0.0
        self._impact_g = 0.0
        self._scale = SimScale(scale_kind, np.random.default_rng(seeds[1]), self._load_g, self.config.substep_s)
        self._splash_rng = np.random.default_rng(seeds[2])
        self._splash_block: list[float] = []
        self._splash_next = 0
        self._fluid_steps = 0
        self._last_load = self._load_g  # the mean load at the last step boundary
        self._steps = 0  # raw samples produced
        self._pending_load: list[float] = []
        self._connected = False
        self._closed = False

    # --- Rig protocol -------------------------------------------------------------------------

    def connect(self) -> None:
        if self._closed:
            raise RigFault("the simulated rig is closed", hint="create a new SimRig for another pour")
        self._connected = True

    def read(self) -> RigReading:
        self._require_connected()
        self._advance()
        now = self.clock.now()
        # The scale takes the substeps' loads and hands back what reached the host by now, stamped on arrival.
        t, raw, stable = self._scale.sample(self._pending_load, now)
        self._pending_load.clear()
        weight = self._calibration(raw) if self._calibration is not None and len(raw) else raw
        return RigReading(t_s=now, angle_deg=self._motor.angle_deg, weight_t_s=t, weight_g=weight,
                          weight_stable=stable)

    def command_velocity(self, omega_deg_s: float) -> None:
        self._require_connected()
        self._advance()
        self._motor.command(float(omega_deg_s))

    def stop(self) -> None:
        if self._connected and not self._closed:
            self.command_velocity(0.0)

    def close(self) -> None:
        self.stop()
        self._connected = False
        self._closed = True

    def __enter__(self) -> SimRig:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close()

    # --- simulation extras ----------------------------------------------------------------------

    def place_on_scale(self, mass_g: float) -> None:
        """Put a known mass on the platform (negative: take it off) from now on."""
        self._advance()
        if self._load_g + mass_g < 0.0:
            raise ValueError(f"cannot remove {-mass_g:g} g: only {self._load_g:.1f} g was placed on the scale")
        self._load_g += mass_g

    def truth(self) -> SimTruth:
        self._advance()
        source = self._source
        return SimTruth(
            t_s=self._fluid_steps * self.config.fluid_step_s,
            angle_deg=self._motor.true_angle_deg,
            omega_deg_s=self._motor.velocity_deg_s,
            source_g=source.volume_ml * self._density,
            received_g=self._received_g,
            in_flight_g=self._stream.in_flight_g,
            film_g=self._film.mass_g if self._film is not None else 0.0,
            spilled_g=self._spilled_g,
            head_mm=source.head_mm,
            surface_tilt_deg=getattr(source, "surface_tilt_deg", self._motor.true_angle_deg),
            flow_g_s=source.flow_ml_s * self._density,
            flowing=source.flowing,
            load_g=self._load_g + self._received_g + self._impact_g,
            gauge_pa=getattr(source, "gauge_pa", 0.0),
            surface_slope_deg=getattr(source, "slope_deg", 0.0),
        )

    @property
    def fall_time_s(self) -> float:
        """Fall time of a stream leaving the lip with no downward speed."""
        return self._stream.fall_time_s()

    # --- physics --------------------------------------------------------------------------------

    def _require_connected(self) -> None:
        if not self._connected:
            raise RigFault("the simulated rig is not connected", hint="call connect() or use it in a with block")

    def _advance(self) -> None:
        """Integrate fluid steps up to the clock's present, handing the scale a load per raw sample."""
        dt = self.config.fluid_step_s
        target = int(self.clock.now() / dt + 1e-6)
        if target <= self._fluid_steps:
            return
        motor, source, film, stream = self._motor, self._source, self._film, self._stream
        density = self._density
        pending = self._pending_load
        sample_dt = self.config.substep_s
        n_sample = self._steps + 1  # the next raw sample
        received, spilled, placed, impact = self._received_g, self._spilled_g, self._load_g, self._impact_g
        load_prev = self._last_load
        splash_prev = SPLASH_FRACTION * impact if impact > MIN_SPLASH_G else 0.0
        for k in range(self._fluid_steps + 1, target + 1):
            t = k * dt
            theta0 = motor.true_angle_deg
            wait = motor.pending_s()
            if wait is not None and 0.0 < wait < dt:  # a command takes effect inside this step
                motor.step(wait)
                motor.step(dt - wait)
            else:
                motor.step(dt)
            theta = motor.true_angle_deg
            out_g = source.step(theta0, theta, dt) * density
            if out_g > 0.0 and theta < 0.0:
                spilled += out_g
                out_g = 0.0
            if film is not None:
                out_g = film.step(out_g, source.wetted_width_mm, dt)
            if out_g > 0.0:
                stream.release(t, out_g, source.jet_m_s * max(0.0, -math.cos(math.radians(theta))), dt)
            if stream.in_flight_g > 0.0:
                landed_g, momentum = stream.land(t)
                received += landed_g
                impact = momentum / (G_M_S2 * dt)
            else:
                impact = 0.0
            # Raw samples in this step: the load interpolated linearly across it, plus the splash.
            load = placed + received + impact
            splash = SPLASH_FRACTION * impact if impact > MIN_SPLASH_G else 0.0
            last = int(t / sample_dt + 1e-6)
            if last >= n_sample:
                if load == load_prev and splash == splash_prev == 0.0:
                    pending.extend([load] * (last - n_sample + 1))
                else:
                    # value(j) = load_prev + u_j (load - load_prev), u_j = (j sample_dt - t) / dt + 1
                    du = sample_dt / dt
                    u0 = 1.0 - t / dt
                    rise = load - load_prev
                    samples = range(n_sample, last + 1)
                    if splash > 0.0 or splash_prev > 0.0:
                        grow = splash - splash_prev
                        noise = self._splash_normals(len(samples))
                        pending.extend([load_prev + (u0 + j * du) * rise + (splash_prev + (u0 + j * du) * grow) * z
                                        for j, z in zip(samples, noise, strict=True)])
                    else:
                        pending.extend([load_prev + (u0 + j * du) * rise for j in samples])
                n_sample = last + 1
            load_prev, splash_prev = load, splash
        self._received_g, self._spilled_g, self._impact_g = received, spilled, impact
        self._last_load = load_prev
        self._fluid_steps = target
        self._steps = n_sample - 1

    def _splash_normals(self, n: int) -> list[float]:
        """The next `n` standard normals of the splash stream (drawn in blocks, one per splashed sample)."""
        if self._splash_next + n > len(self._splash_block):
            rest = self._splash_block[self._splash_next:]
            self._splash_block = rest + self._splash_rng.standard_normal(SPLASH_BLOCK).tolist()
            self._splash_next = 0
        start = self._splash_next
        self._splash_next += n
        return self._splash_block[start:start + n]
