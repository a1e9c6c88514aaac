"""The `Rig` protocol every backend implements, and the clocks that pace a pour.

A rig owns a clock. The pour loop sleeps on `rig.clock` and reads the rig; the simulated
rig integrates its physics lazily up to `clock.now()`, so the same loop runs in real time
(a `WallClock`) or as fast as possible (a `VirtualClock`) without a second code path.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol, Self, runtime_checkable

import numpy as np

from pourcli.errors import RigFault  # noqa: F401  (defined with the other errors the CLI maps)


@dataclass(frozen=True, init=False)
class RigReading:
    """One read of the rig: the current angle and every raw scale sample since the last read."""

    t_s: float  # clock time of the read
    angle_deg: float  # 0 = upright, positive = tilted toward pouring
    weight_t_s: np.ndarray  # timestamps of the raw samples (clock seconds), ascending
    weight_g: np.ndarray  # raw scale samples in grams (calibration applied)
    weight_stable: np.ndarray | None = None  # the scale's stability flag per sample; None: it sends none

    def __init__(self, t_s: float, angle_deg: float, weight_t_s: np.ndarray, weight_g: np.ndarray,
                 weight_stable: np.ndarray | None = None) -> None:
        # The generated frozen __init__ sets each field through object.__setattr__: a fast simulated
        # pour reads the rig hundreds of times per pour, so fill the instance's dict at once.
        self.__dict__.update(t_s=t_s, angle_deg=angle_deg, weight_t_s=weight_t_s, weight_g=weight_g,
                             weight_stable=weight_stable)


class Clock(Protocol):
    def now(self) -> float:
        """The rig's time: how far its world has moved."""
        ...

    def sleep_until(self, t_s: float) -> None: ...

    def lateness(self, t_s: float) -> float:
        """How late the host is against the schedule time `t_s` (after `sleep_until(t_s)`)."""
        ...


def _sleep_until_wall(deadline: float) -> None:
    # Sleep most of the way, then spin the last millisecond: time.sleep alone overshoots by
    # 50-100 us on Linux (more on a busy VM), which shows as tick jitter.
    while True:
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return
        if remaining > 0.0015:
            time.sleep(remaining - 0.001)


class WallClock:
    """Real time, zero at construction: the clock of real hardware."""

    def __init__(self) -> None:
        self._t0 = time.perf_counter()

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t_s: float) -> None:
        _sleep_until_wall(self._t0 + t_s)

    def lateness(self, t_s: float) -> float:
        return self.now() - t_s


class VirtualClock:
    """Simulated time that jumps forward on every sleep: runs as fast as the CPU allows."""

    def __init__(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> None:
        self._t = max(self._t, t_s)

    def lateness(self, t_s: float) -> float:
        return 0.0


class PacedClock:
    """Simulated time paced to the wall clock: a simulated rig in real time, for a person to watch.

    It sleeps like real time, but simulated time only moves on the loop's schedule, so a host
    stall pauses the simulated world instead of letting it pour on uncontrolled (a real rig's
    hazard, which `WallClock` keeps). A pour is therefore identical to one in fast mode for the
    same seed. After a stall the pacing is re-anchored rather than caught up in a burst.
    """

    def __init__(self) -> None:
        self._t = 0.0
        self._wall0: float | None = None  # wall time of simulated time 0, set by the first sleep
        self._behind = 0.0  # host lateness at the last wake-up

    def now(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> None:
        if self._wall0 is None:
            self._wall0 = time.perf_counter() - self._t
        deadline = self._wall0 + t_s
        _sleep_until_wall(deadline)
        self._behind = time.perf_counter() - deadline
        if self._behind > 0.05:
            self._wall0 += self._behind
        self._t = max(self._t, t_s)

    def lateness(self, t_s: float) -> float:
        return self._behind


class Device:
    """`with device:` connects it and closes it on every way out (the rigs and their devices)."""

    def connect(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@runtime_checkable
class Rig(Protocol):
    """A motor that tilts the source container and a scale under the receiving one.

    Lifecycle: `connect()`, then reads and velocity commands, then `close()` (velocity 0 and,
    on hardware, torque off). Use it as a context manager so every exit path stops the motor.
    """

    kind: str  # "sim" | "hardware"
    clock: Clock

    def connect(self) -> None: ...

    def read(self) -> RigReading: ...

    def command_velocity(self, omega_deg_s: float) -> None: ...

    def stop(self) -> None:
        """Command zero velocity now (the motor holds its angle)."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Rig: ...

    def __exit__(self, *exc: object) -> None: ...


@runtime_checkable
class KnowsTruth(Protocol):
    """A rig that knows what the receiving container really holds, apart from its scale.

    The simulated rig does (`SimRig.truth()` has the whole state); a hardware rig does not: there
    the scale is the only measurement of the poured mass. The pour loop records the truth when the
    rig has it.
    """

    def received_g(self) -> float:
        """The mass landed in the receiving container so far (the pour loop asks at every tick)."""
        ...
