"""The container and material library: shipped TOML data, extendable by the user.

`$POUR_HOME/containers.toml` and `$POUR_HOME/materials.toml` (same format as the shipped
files in `pourcli/data/`) add entries or override shipped ones by id.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

from pourcli import workspace
from pourcli.errors import BadInput

if TYPE_CHECKING:
    import numpy as np

DATA_DIR = Path(__file__).parent / "data"


class LibraryError(BadInput):
    """An unknown id or a malformed library entry."""


@dataclass(frozen=True)
class Container:
    id: str
    name: str
    H_mm: float
    D_mm: float
    profile_mm: tuple[tuple[float, float], ...]  # (z, inner radius) from base to lip
    lip_cd: float = 0.8
    spout_depth_mm: float = 0.0
    spout_width_mm: float = 0.0
    film_length_mm: float = 15.0  # wetted run of rim and outer lip the stream drains over (drip film)
    training: bool = False
    evaluation: bool = False

    @property
    def kappa_per_mm(self) -> float:
        return 2.0 / self.D_mm

    @property
    def lip_radius_mm(self) -> float:
        return self.profile_mm[-1][1]

    @property
    def body_radius_mm(self) -> float:
        return max(r for _, r in self.profile_mm)

    @property
    def is_bottle(self) -> bool:
        """A neck much narrower than the body: flow is limited by the neck, and it glugs."""
        return self.lip_radius_mm < 0.6 * self.body_radius_mm

    def radius_at(self, z_mm: np.ndarray | float) -> np.ndarray:
        import numpy as np  # here, not at the top: listing the library needs no numpy

        z, r = np.array(self.profile_mm, dtype=float).T
        return np.interp(z_mm, z, r)

    @property
    def capacity_ml(self) -> float:
        """Brim-full volume of the inner profile (1 mL = 1000 mm^3), exact for its linear pieces.

        The profile is clamped to [0, H] as `radius_at` is (np.interp holds the end radii).
        """
        points = [(min(max(z, 0.0), self.H_mm), r) for z, r in self.profile_mm]
        points = [(0.0, points[0][1]), *points, (self.H_mm, points[-1][1])]
        volume = sum(
            math.pi * (z1 - z0) * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0  # a frustum
            for (z0, r0), (z1, r1) in zip(points, points[1:], strict=False)
        )
        return volume / 1000.0

    @property
    def default_fill_ml(self) -> float:
        """A sensible fill for `pour run` when no --initial is given: 80% of the capacity, rounded."""
        return rounded_fill(0.8 * self.capacity_ml, self.capacity_ml)


@dataclass(frozen=True)
class Material:
    id: str
    name: str
    kind: str  # "liquid" | "granular"
    density_g_per_ml: float
    viscosity_cP: float = 1.0
    surface_tension_N_m: float = 0.072
    grain_d_mm: float = 0.0
    repose_deg: float = 0.0
    repose_dynamic_deg: float = 0.0
    beverloo_c: float = 0.58  # grains: discharge coefficient of the Beverloo law
    beverloo_k: float = 1.5  # grains: empty-annulus width in grain diameters (opening shrinks by k*d)
    avalanche_deg_s: float = 40.0  # grains: how fast an avalanching surface relaxes toward repose_dynamic_deg

    @property
    def kinematic_viscosity_mm2_s(self) -> float:
        """nu = mu / rho (1 cSt = 1 mm^2/s = 1 cP / (1 g/mL))."""
        return self.viscosity_cP / self.density_g_per_ml

    @property
    def capillary_length_mm(self) -> float:
        """sqrt(sigma / (rho g)): the head a liquid holds above a lip before it spills."""
        return 1000.0 * math.sqrt(self.surface_tension_N_m / (1000.0 * self.density_g_per_ml * 9.81))

    @property
    def is_granular(self) -> bool:
        return self.kind == "granular"

    @property
    def unit(self) -> str:
        """The unit amounts are given in: mL for liquids, g for grains."""
        return "g" if self.is_granular else "mL"

    def to_grams(self, amount: float) -> float:
        return amount if self.is_granular else amount * self.density_g_per_ml

    def from_grams(self, grams: float) -> float:
        return grams if self.is_granular else grams / self.density_g_per_ml


@dataclass(frozen=True)
class Library:
    containers: dict[str, Container] = field(default_factory=dict)
    materials: dict[str, Material] = field(default_factory=dict)

    def container(self, container_id: str) -> Container:
        try:
            return self.containers[container_id]
        except KeyError:
            known = ", ".join(sorted(self.containers))
            raise LibraryError(f"unknown container {container_id!r} (known: {known})") from None

    def material(self, material_id: str) -> Material:
        try:
            return self.materials[material_id]
        except KeyError:
            known = ", ".join(sorted(self.materials))
            raise LibraryError(f"unknown material {material_id!r} (known: {known})") from None


def _read_toml(path: Path) -> dict:
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise LibraryError(f"{path}: not valid TOML ({e})") from None
    except OSError as e:
        raise LibraryError(f"cannot read {path}: {e.strerror or e}") from None
    if bad := next((k for k, v in data.items() if not isinstance(v, dict)), None):
        raise LibraryError(f"{path}: {bad!r} is not a table: each entry is a [section]")
    return data


# What a library entry's numbers may be: past these the simulator is not a rig any more (a container
# a kilometre wide asked the tilt tables for 98 GiB) or its physics divides by zero.
_CONTAINER_RANGES = {"H_mm": (5.0, 1000.0), "D_mm": (5.0, 1000.0), "lip_cd": (0.3, 1.0),
                     "spout_depth_mm": (0.0, 100.0), "spout_width_mm": (0.0, 1000.0), "film_length_mm": (0.0, 200.0)}
_MATERIAL_RANGES = {"density_g_per_ml": (0.005, 25.0),  # (grains: bulk, popped popcorn ~0.02)
                    "viscosity_cP": (0.1, 1e7), "surface_tension_N_m": (0.0, 1.0),
                    "grain_d_mm": (0.0, 50.0), "repose_deg": (0.0, 89.0), "repose_dynamic_deg": (0.0, 89.0),
                    "beverloo_c": (0.01, 2.0), "beverloo_k": (0.0, 10.0), "avalanche_deg_s": (0.1, 1000.0)}


def _check_numbers(what: str, raw: dict, ranges: dict[str, tuple[float, float]], source: Path) -> None:
    for name, (low, high) in ranges.items():
        if name not in raw:
            continue
        value = raw[name]
        if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
            raise LibraryError(f"{source}: {what}: {name} must be a number from {low:g} to {high:g}, got {value!r}")


def _container(cid: str, raw: dict, source: Path) -> Container:
    _check_numbers(f"container {cid!r}", raw, _CONTAINER_RANGES, source)
    for flag in ("training", "evaluation"):
        if not isinstance(raw.get(flag, False), bool):
            raise LibraryError(f"{source}: container {cid!r}: {flag} must be true or false")
    try:
        profile = tuple((float(z), float(r)) for z, r in raw["profile_mm"])
        c = Container(
            id=cid,
            name=str(raw.get("name", cid)),
            H_mm=float(raw["H_mm"]),
            D_mm=float(raw["D_mm"]),
            profile_mm=profile,
            lip_cd=float(raw.get("lip_cd", 0.8)),
            spout_depth_mm=float(raw.get("spout_depth_mm", 0.0)),
            spout_width_mm=float(raw.get("spout_width_mm", 0.0)),
            film_length_mm=float(raw.get("film_length_mm", 15.0)),
            training=bool(raw.get("training", False)),
            evaluation=bool(raw.get("evaluation", False)),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise LibraryError(f"{source}: container {cid!r} is malformed ({e})") from None
    zs = [z for z, _ in profile]
    if len(profile) < 2 or zs != sorted(zs) or zs[0] != 0.0 or abs(zs[-1] - c.H_mm) > 1e-6:
        raise LibraryError(f"{source}: container {cid!r}: profile must run from z=0 to z=H_mm")
    if not all(0 < r <= 500 and math.isfinite(z) for z, r in profile):
        raise LibraryError(f"{source}: container {cid!r}: profile radii must be from 0 to 500 mm (and not 0)")
    return c


def _material(mid: str, raw: dict, source: Path) -> Material:
    if "density_g_per_ml" not in raw:
        raise LibraryError(f"{source}: material {mid!r} needs density_g_per_ml")
    _check_numbers(f"material {mid!r}", raw, _MATERIAL_RANGES, source)
    try:
        m = Material(id=mid, **{k: raw[k] for k in raw})
    except TypeError as e:
        raise LibraryError(f"{source}: material {mid!r} is malformed ({e})") from None
    if m.kind not in ("liquid", "granular") or not isinstance(m.name, str):
        raise LibraryError(f"{source}: material {mid!r}: kind must be \"liquid\" or \"granular\", name a text")
    if m.is_granular and not (0 < m.repose_dynamic_deg <= m.repose_deg < 90 and m.grain_d_mm > 0):
        raise LibraryError(f"{source}: material {mid!r}: grains need repose angles and grain_d_mm")
    return m


@cache
def _load(home: Path, stamps: tuple[int, ...]) -> Library:
    """The merged library; `stamps` (modification times of the user files) keys the cache."""
    containers: dict[str, Container] = {}
    materials: dict[str, Material] = {}
    for source in (DATA_DIR / "containers.toml", home / "containers.toml"):
        if source.exists():
            for cid, raw in _read_toml(source).items():
                containers[cid] = _container(cid, raw, source)
    for source in (DATA_DIR / "materials.toml", home / "materials.toml"):
        if source.exists():
            for mid, raw in _read_toml(source).items():
                materials[mid] = _material(mid, raw, source)
    return Library(containers, materials)


def load_library() -> Library:
    """The shipped library merged with the workspace's own additions."""
    home = workspace.home().resolve()
    user_files = (home / "containers.toml", home / "materials.toml")
    stamps = tuple(p.stat().st_mtime_ns if p.exists() else 0 for p in user_files)
    return _load(home, stamps)


def rounded_fill(fill: float, limit: float) -> float:
    """`fill` rounded to 10 (a tiny one to two significant digits), unless that makes it nothing or
    more than `limit`."""
    rounded = round(fill, -1) if fill >= 10 else float(f"{fill:.2g}")
    return rounded if 0 < rounded <= limit else fill


def capacity_in_unit(container: Container, material: Material) -> float:
    """The container's capacity in the material's unit: mL for liquids, g of that material for grains."""
    return container.capacity_ml if material.unit == "mL" else container.capacity_ml * material.density_g_per_ml
