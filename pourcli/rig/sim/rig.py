"""`SimRig`: the embedded default rig, a motor, a source container, a stream and a scale in software.

Physics is integrated lazily up to `clock.now()` whenever the rig is read or commanded, in fixed
fluid steps (`fluid_step_s`, 1/240 s: four per 60 Hz tick) with integration that is exact or
implicit where the dynamics are stiff (the slosh mode, the glugging neck, the lip film), so the
result hardly depends on the step; where the source allows it, several steps are taken as one
(`merge_steps`). With a `VirtualClock` the pour loop runs as fast as the CPU allows; with a
`PacedClock` the identical loop runs in real time.

Each step: the motor moves; the source (liquid pool or grain pile) sheds what is above its lip;
liquids pass through the lip film; the stream carries parcels down to the receiver. The scale
senses, once per raw sample (`substep_s`, 1 kHz), tare + received mass + stream impact (+ anything
`place_on_scale` put there), interpolated between steps (in numpy, once per advance), plus the
splash of the stream hitting the receiver: seeded force noise of `SPLASH_FRACTION` of the impact
force (zero without a stream). Mass is conserved exactly: initial = source + film + in flight +
received + spilled (tilting back past upright pours over the far rim, onto the floor).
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
QUIET_BLOCK = 256  # samples of one standing load, sliced per advance
SAMPLE_AXIS = 65536  # raw sample numbers kept as floats for the interpolation (a minute at 1 kHz; grows)
MIN_SPLASH_G = 0.01  # below this impact force (a drip) there is no splash
RADIANS = math.pi / 180.0  # math.radians' factor, without its call


@dataclass(frozen=True)
class SimRigConfig:
    substep_s: float = 0.001  # raw scale sample period: the load is handed to the scale at this rate
    fluid_step_s: float = 1.0 / 240.0  # physics step (four per 60 Hz tick)
    # At most this many fluid steps are taken as one where the source allows it (its `merge_steps`:
    # a liquid in a cup, a bottle or grains at rest below the lip; not a glugging bottle nor an
    # avalanche, nor their onsets): the slosh mode is exact and a cup's outflow second order at any
    # step, so results move by ~0.01% (tests/sim/test_sim_fixed_results.py). The motor keeps the
    # fine step. 1: always the fine step.
    merge_steps: int = 4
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
        # What the trial's `calibration` attribute records: the fit's coefficients, () for a bare function
        self.calibration_coefficients: tuple[float, ...] = tuple(getattr(calibration, "coefficients", ()))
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
        self._splash_block = np.zeros(0)
        self._splash_next = 0
        self._dt = self.config.fluid_step_s
        self._fluid_steps = 0
        self._last_load = self._load_g  # the mean load at the last step boundary
        self._last_splash = 0.0  # and the splash amplitude there
        self._steps = 0  # raw samples produced
        self._per_step = self._dt / self.config.substep_s  # raw samples per fluid step
        self._axis = np.arange(SAMPLE_AXIS, dtype=float)  # sample numbers, sliced (grown on demand) per advance
        self._quiet_load, self._quiet_value = np.zeros(0), math.nan
        self._pending_load: list[np.ndarray] = []  # the raw samples' loads not yet handed to the scale
        self._connected = False
        self._closed = False

    # --- Rig protocol -------------------------------------------------------------------------

    def connect(self) -> None:
        if self._closed:
            raise RigFault("the simulated rig is closed", hint="create a new SimRig for another pour")
        self._connected = True

    def read(self) -> RigReading:
        if not self._connected:
            raise self._not_connected()
        now = self.clock.now()
        if int(now / self._dt + 1e-6) > self._fluid_steps:  # (`_advance`'s test, inlined: read once per tick)
            self._advance()
        # The scale takes the substeps' loads and hands back what reached the host by now, stamped on arrival.
        pending = self._pending_load
        load = pending[0] if len(pending) == 1 else np.concatenate(pending) if pending else np.zeros(0)
        pending.clear()
        t, raw, stable = self._scale.sample(load, now)
        weight = self._calibration(raw) if self._calibration is not None and len(raw) else raw
        return RigReading(t_s=now, angle_deg=self._motor.angle_deg, weight_t_s=t, weight_g=weight,
                          weight_stable=stable)

    def command_velocity(self, omega_deg_s: float) -> None:
        if not self._connected:
            raise self._not_connected()
        if int(self.clock.now() / self._dt + 1e-6) > self._fluid_steps:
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

    def received_g(self) -> float:
        """`truth().received_g` alone, without building the whole truth (the pour loop's, every tick)."""
        self._advance()
        return self._received_g

    @property
    def fall_time_s(self) -> float:
        """Fall time of a stream leaving the lip with no downward speed."""
        return self._stream.fall_time_s()

    # --- physics --------------------------------------------------------------------------------

    @staticmethod
    def _not_connected() -> RigFault:
        return RigFault("the simulated rig is not connected", hint="call connect() or use it in a with block")

    def _advance(self) -> None:
        """Integrate fluid steps up to the clock's present, handing the scale a load per raw sample.

        The steps record the mean load (and the splash's amplitude) at their ends; the raw samples
        between are made once per call, interpolated linearly in numpy, rather than step by step.
        """
        dt = self._dt
        target = int(self.clock.now() / dt + 1e-6)
        first = self._fluid_steps
        if target <= first:
            return
        motor, film, stream = self._motor, self._film, self._stream
        source_step, motor_advance = self._source.step, motor.advance
        density = self._density
        received, spilled, placed, impact = self._received_g, self._spilled_g, self._load_g, self._impact_g
        impact_per_momentum = 1.0 / (G_M_S2 * dt)
        # Step-end knots of the load and splash amplitude; the first is where the last call ended.
        knot_load, knot_splash = [self._last_load], [self._last_splash]
        quiet = True  # the load stood still and nothing splashed: every sample is the same load
        source = self._source
        merge = self.config.merge_steps
        per_step = self._per_step
        knots = [first * per_step]  # the knots on the raw samples' axis (sample j at j)
        k = first
        while k < target:
            # Where the source allows, several fluid steps are taken as one (see `merge_steps`).
            n = min(source.merge_steps, merge, target - k)
            step = n * dt
            k += n
            t = k * dt
            theta0 = motor.true_angle_deg
            motor_advance(dt, n)  # the motor keeps the fine step: its trajectory does not depend on `n`
            theta = motor.true_angle_deg
            out_g = source_step(theta0, theta, step) * density
            if out_g > 0.0 and theta < 0.0:
                spilled += out_g
                out_g = 0.0
            if film is not None:
                out_g = film.step(out_g, source.wetted_width_mm, step)
            if out_g > 0.0:
                stream.release(t, out_g, source.jet_m_s * max(0.0, -math.cos(theta * RADIANS)), step)
            if stream.in_flight_g > 0.0:
                landed_g, momentum = stream.land(t)
                received += landed_g
                impact = momentum * impact_per_momentum / n
            else:
                impact = 0.0
            load = placed + received + impact
            splash = SPLASH_FRACTION * impact if impact > MIN_SPLASH_G else 0.0
            if quiet and (splash > 0.0 or load != knot_load[-1]):
                quiet = False
            knots.append(k * per_step)
            knot_load.append(load)
            knot_splash.append(splash)
        self._received_g, self._spilled_g, self._impact_g = received, spilled, impact
        self._last_load, self._last_splash = load, splash
        self._fluid_steps = target
        self._emit_samples(target, knots, knot_load, knot_splash, quiet)

    def _emit_samples(self, last_step: int, knots: list[float], knot_load: list[float],
                      knot_splash: list[float], quiet: bool) -> None:
        """The raw samples up to the end of step `last_step`: the knots interpolated, plus the splash.

        The splash is seeded force noise: one standard normal per sample whose amplitude is not
        zero, so the noise does not depend on how the steps were chunked into calls.
        """
        n0 = self._steps + 1
        n1 = int(last_step * self._dt / self.config.substep_s + 1e-6)
        if n1 < n0:
            return
        self._steps = n1
        if quiet:  # a view of one filled block while the load stands still (nothing writes into the loads)
            n, value = n1 - n0 + 1, knot_load[-1]
            if value != self._quiet_value or n > len(self._quiet_load):
                self._quiet_load, self._quiet_value = np.full(max(n, QUIET_BLOCK), value), value
            self._pending_load.append(self._quiet_load[:n])
            return
        if n1 >= len(self._axis):
            self._axis = np.arange(2 * n1, dtype=float)
        samples = self._axis[n0:n1 + 1]
        load = np.interp(samples, knots, knot_load)
        if min(knot_splash) > 0.0:  # splashing throughout
            amplitude = np.interp(samples, knots, knot_splash)
            amplitude *= self._splash_normals(n1 - n0 + 1)
            load += amplitude
        elif any(knot_splash):  # the splash starts or ends here: noise only where its amplitude is not zero
            amplitude = np.interp(samples, knots, knot_splash)
            noisy = amplitude > 0.0
            amplitude[noisy] *= self._splash_normals(int(np.count_nonzero(noisy)))
            load += amplitude
        self._pending_load.append(load)

    def _splash_normals(self, n: int) -> np.ndarray:
        """The next `n` standard normals of the splash stream (drawn in blocks, one per splashed sample)."""
        if self._splash_next + n > len(self._splash_block):
            rest = self._splash_block[self._splash_next:]
            self._splash_block = np.concatenate([rest, self._splash_rng.standard_normal(max(SPLASH_BLOCK, n))])
            self._splash_next = 0
        start = self._splash_next
        self._splash_next += n
        return self._splash_block[start:start + n]
