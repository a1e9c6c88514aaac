"""`SimRig`: the embedded default rig, a motor, a source container, a stream and a scale in software.

Physics is integrated lazily, in fixed 1 ms substeps (one raw scale sample each), up to
`clock.now()` whenever the rig is read or commanded. With a `VirtualClock` the pour loop runs as
fast as the CPU allows; with a `PacedClock` the identical loop runs in real time.

Each substep: the motor moves; the source (liquid pool or grain pile) sheds what is above its lip;
liquids pass through the lip film; the stream carries parcels down to the receiver; the scale
senses tare + received mass + stream impact (+ anything `place_on_scale` put there). Mass is
conserved exactly: initial = source + film + in flight + received + spilled (tilting back past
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


@dataclass(frozen=True)
class SimRigConfig:
    substep_s: float = 0.001  # physics step = raw scale sample period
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
    flow_g_s: float  # leaving over the lip now
    flowing: bool
    load_g: float  # true load on the scale (tare + received + impact + placed masses)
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
        pile = GrainPile if material.is_granular else LiquidPool
        self._source: LiquidPool | GrainPile = pile(container, material, volume_ml)
        self._film = None if material.is_granular else LipFilm(container, material)
        self._stream = Stream(self.config.drop_mm)
        self._motor = SimMotor(self.config.motor)
        seeds = np.random.SeedSequence(seed).spawn(2)
        setup_rng = np.random.default_rng(seeds[0])
        self._load_g = float(setup_rng.uniform(*self.config.tare_range_g))  # tare + placed masses
        self._received_g = 0.0
        self._spilled_g = 0.0
        self._impact_g = 0.0
        self._scale = SimScale(scale_kind, np.random.default_rng(seeds[1]), self._load_g, self.config.substep_s)
        self._steps = 0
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
            t_s=self._steps * self.config.substep_s,
            angle_deg=self._motor.true_angle_deg,
            omega_deg_s=self._motor.velocity_deg_s,
            source_g=source.volume_ml * self._density,
            received_g=self._received_g,
            in_flight_g=self._stream.in_flight_g,
            film_g=self._film.mass_g if self._film is not None else 0.0,
            spilled_g=self._spilled_g,
            head_mm=source.head_mm,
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
        """Integrate substeps up to the clock's present."""
        dt = self.config.substep_s
        target = int(self.clock.now() / dt + 1e-9)
        motor, source, film, stream = self._motor, self._source, self._film, self._stream
        density = self._density
        pending = self._pending_load
        for k in range(self._steps + 1, target + 1):
            t = k * dt
            motor.step(dt)
            theta = motor.true_angle_deg
            out_g = source.step(theta, dt) * density
            if theta < 0.0:
                self._spilled_g += out_g
                out_g = 0.0
            if film is not None:
                out_g = film.step(out_g, source.wetted_width_mm, dt)
            stream.release(t, out_g, source.jet_m_s * max(0.0, -math.cos(math.radians(theta))))
            landed_g, momentum = stream.land(t)
            self._received_g += landed_g
            self._impact_g = momentum / (G_M_S2 * dt)
            pending.append(self._load_g + self._received_g + self._impact_g)
        self._steps = max(self._steps, target)
