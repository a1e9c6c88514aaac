"""Tilted-container geometry: retained volume, head above the lip and lip-flow integrals.

Model. The container is an axisymmetric inner profile r(z) (base at z = 0, lip at z = H), tilted by
theta about a horizontal axis so that the lip side at x = +R goes down. A point (x, y, z) of the
container sits at height Z = z cos(theta) - x sin(theta). The liquid surface is a horizontal plane;
the volume below a plane Z = Zs is the sum, over thin z-slices of the profile, of the circular
segment of each slice on the low side of the plane (the cross-section method of Reyes-Montiel et al.
2022). From it we tabulate, per container:

- `V_s(theta)`: the volume held below the plane through the lowest lip point (the ladle model's
  retained volume). Flow can start only once the contents exceed it: the critical angle.
- `E(theta, h)`: the volume between that plane and a surface h mm above it, so that the head of an
  over-full container is h = E^-1(V - V_s). It is the ladle model's A(theta) dh, without assuming
  A constant (bottles past 90 deg fill their body, not their neck).
- Lip-flow integrals over the opening below the surface, b(y) being the width of the opening at
  height y above the lowest lip point (a tilted circle, plus a V spout when the container has one):
  `G_in(h) = integral b(y) sqrt(2 g (h - y)) dy` (weir / orifice flow, Torricelli per strip: a round
  rim gives q ~ h^2 at small heads, a full opening q ~ sqrt(h)) and
  `G_visc(h)`: the viscous (lubrication) limit, the Nusselt flux g d^3 s / (3 nu) per unit width of a
  sheet of depth d = h - y(x) over the lip, whose driving slope s = min(1, d / R_lip) comes from the
  drawdown of the surface over about a lip radius; integrated over the width by parts. Divide by nu
  (mm^2/s) for a flow rate.

Tables are computed once per container geometry on a 1 deg theta grid and a head grid dense near
zero, kept in memory per Container and on disk (`tablecache`, keyed by the geometry), so a new
process loads them instead of recomputing. Lookups are plain-float interpolation so that the
physics loop stays fast in pure Python; `head_for` + the `*_at` methods share one theta row per step.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

from pourcli.containers import Container

G_MM_S2 = 9810.0  # gravity in mm/s^2
THETA_MAX_DEG = 180.0
THETA_STEP_DEG = 1.0
HEAD_POINTS = 72  # head grid h_k = h_max (k/K)^2, k = 0..K
SLICE_MM = 1.0  # z-slice thickness for the volume integrals
WIDTH_POINTS = 160  # y points per lip-flow integral


@dataclass(frozen=True)
class TiltTables:
    """Per-geometry lookup tables (volumes in mL, lengths in mm, flow integrals in mL/s)."""

    capacity_ml: float
    theta_step: float
    h_max: float
    retained: list[float]  # V_s at theta_i
    mouth_top: list[float]  # height of the top of the opening above its lowest point, at theta_i
    excess: list[list[float]]  # E(theta_i, h_k), ascending in k
    g_inertial: list[list[float]]  # G_in(theta_i, h_k)
    g_viscous: list[list[float]]  # G_visc(theta_i, h_k)
    width: list[list[float]]  # b(h_k): wetted lip width at head h_k

    def _row(self, theta_deg: float) -> tuple[int, float]:
        x = (theta_deg if theta_deg < THETA_MAX_DEG else THETA_MAX_DEG) / self.theta_step if theta_deg > 0.0 else 0.0
        i = int(x)
        last = len(self.retained) - 2
        if i > last:
            i = last
        return i, x - i

    def _k(self, h_mm: float) -> tuple[int, float]:
        h_max = self.h_max
        x = math.sqrt((h_mm if h_mm < h_max else h_max) / h_max) * HEAD_POINTS if h_mm > 0.0 else 0.0
        k = int(x)
        if k > HEAD_POINTS - 1:
            k = HEAD_POINTS - 1
        return k, x - k

    def mouth_top_at(self, i: int, f: float) -> float:
        m = self.mouth_top
        return m[i] + f * (m[i + 1] - m[i])

    def head_for(self, theta_deg: float, volume_ml: float) -> tuple[int, float, float]:
        """(row, fraction, head) of `volume_ml` at tilt `theta_deg`: the per-step lookup, inlined."""
        x = (theta_deg if theta_deg < THETA_MAX_DEG else THETA_MAX_DEG) / self.theta_step if theta_deg > 0.0 else 0.0
        i = int(x)
        if i > len(self.retained) - 2:
            i = len(self.retained) - 2
        f = x - i
        r = self.retained
        excess = volume_ml - (r[i] + f * (r[i + 1] - r[i]))
        if excess <= 0.0:
            return i, f, 0.0
        grid, heads = self._head_grid, []
        for row in (self.excess[i], self.excess[i + 1]):  # `_head_in_row` of both rows, inlined
            k = bisect_left(row, excess)
            if k >= len(row):
                heads.append(self.h_max)
            elif k == 0:
                heads.append(0.0)
            else:
                e0, e1 = row[k - 1], row[k]
                h0 = grid[k - 1]
                heads.append(h0 + (grid[k] - h0) * (excess - e0) / (e1 - e0) if e1 > e0 else h0)
        return i, f, (1.0 - f) * heads[0] + f * heads[1]

    def lip_flow_at(self, i: int, f: float, h_mm: float) -> tuple[float, float, float]:
        """(G_in, G_visc, wetted width) at row (i, f) and head h, sharing one head interpolation."""
        h_max = self.h_max
        x = math.sqrt((h_mm if h_mm < h_max else h_max) / h_max) * HEAD_POINTS if h_mm > 0.0 else 0.0
        k = int(x)
        if k > HEAD_POINTS - 1:
            k = HEAD_POINTS - 1
        u = x - k
        r0, r1 = self.g_inertial[i], self.g_inertial[i + 1]
        a = r0[k] + u * (r0[k + 1] - r0[k])
        g_in = a + f * (r1[k] + u * (r1[k + 1] - r1[k]) - a)
        r0, r1 = self.g_viscous[i], self.g_viscous[i + 1]
        a = r0[k] + u * (r0[k + 1] - r0[k])
        g_visc = a + f * (r1[k] + u * (r1[k + 1] - r1[k]) - a)
        r0, r1 = self.width[i], self.width[i + 1]
        a = r0[k] + u * (r0[k + 1] - r0[k])
        return g_in, g_visc, a + f * (r1[k] + u * (r1[k + 1] - r1[k]) - a)

    def lip_integrals_at(self, i: int, f: float, h_mm: float) -> tuple[float, float]:
        """(G_in, G_visc) at row (i, f) and head h."""
        h_max = self.h_max  # (`_k`, inlined: a glugging bottle asks twice per step)
        x = math.sqrt((h_mm if h_mm < h_max else h_max) / h_max) * HEAD_POINTS if h_mm > 0.0 else 0.0
        k = int(x)
        if k > HEAD_POINTS - 1:
            k = HEAD_POINTS - 1
        u = x - k
        a0, a1 = self.g_inertial[i], self.g_inertial[i + 1]
        b0, b1 = self.g_viscous[i], self.g_viscous[i + 1]
        a = a0[k] + u * (a0[k + 1] - a0[k])
        g_in = a + f * (a1[k] + u * (a1[k + 1] - a1[k]) - a)
        b = b0[k] + u * (b0[k + 1] - b0[k])
        return g_in, b + f * (b1[k] + u * (b1[k + 1] - b1[k]) - b)

    def width_at(self, i: int, f: float, h_mm: float) -> float:
        h_max = self.h_max  # (`_k`, inlined)
        x = math.sqrt((h_mm if h_mm < h_max else h_max) / h_max) * HEAD_POINTS if h_mm > 0.0 else 0.0
        k = int(x)
        if k > HEAD_POINTS - 1:
            k = HEAD_POINTS - 1
        u = x - k
        r0, r1 = self.width[i], self.width[i + 1]
        a = r0[k] + u * (r0[k + 1] - r0[k])
        return a + f * (r1[k] + u * (r1[k + 1] - r1[k]) - a)

    def retained_ml(self, theta_deg: float) -> float:
        i, f = self._row(theta_deg)
        return self.retained[i] + f * (self.retained[i + 1] - self.retained[i])

    def mouth_top_mm(self, theta_deg: float) -> float:
        i, f = self._row(theta_deg)
        return self.mouth_top[i] + f * (self.mouth_top[i + 1] - self.mouth_top[i])

    def head_mm(self, theta_deg: float, excess_ml: float) -> float:
        """Height of the surface above the lowest lip point when `excess_ml` sits above V_s."""
        if excess_ml <= 0.0:
            return 0.0
        i, f = self._row(theta_deg)
        return (1.0 - f) * self._head_in_row(i, excess_ml) + f * self._head_in_row(i + 1, excess_ml)

    @cached_property
    def _head_grid(self) -> list[float]:
        """h_k, the heads of the table's columns."""
        return [self.h_max * (k / HEAD_POINTS) ** 2 for k in range(HEAD_POINTS + 1)]

    def _head_in_row(self, i: int, excess_ml: float) -> float:
        row = self.excess[i]
        k = bisect_left(row, excess_ml)
        if k >= len(row):
            return self.h_max
        if k == 0:
            return 0.0
        e0, e1 = row[k - 1], row[k]
        h0, h1 = self._head_grid[k - 1], self._head_grid[k]
        return h0 + (h1 - h0) * (excess_ml - e0) / (e1 - e0) if e1 > e0 else h0

    def _bilinear(self, table: list[list[float]], theta_deg: float, h_mm: float) -> float:
        i, f = self._row(theta_deg)
        k, u = self._k(h_mm)
        r0, r1 = table[i], table[i + 1]
        a = r0[k] + u * (r0[k + 1] - r0[k])
        b = r1[k] + u * (r1[k + 1] - r1[k])
        return a + f * (b - a)

    def inertial_ml_s(self, theta_deg: float, h_mm: float) -> float:
        """G_in: multiply by a discharge coefficient for the flow rate in mL/s."""
        return self._bilinear(self.g_inertial, theta_deg, h_mm)

    def viscous_ml_s(self, theta_deg: float, h_mm: float) -> float:
        """G_visc: divide by the kinematic viscosity (mm^2/s) for the viscous-limit flow in mL/s."""
        return self._bilinear(self.g_viscous, theta_deg, h_mm)

    def wetted_width_mm(self, theta_deg: float, h_mm: float) -> float:
        return self._bilinear(self.width, theta_deg, h_mm)


def _segment_area(r: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Area of the part x > x0 of a disk of radius r centred at x = 0."""
    u = np.clip(x0 / r, -1.0, 1.0)
    return r**2 * (np.arccos(u) - u * np.sqrt(1.0 - u**2))


def _volume_below(z: np.ndarray, r: np.ndarray, theta: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Volume (mL) of the container below Z = level, for each (theta, level) pair (broadcast shapes).

    z, r: slice midpoints and radii (1-D). theta, level: arrays of one shape S; result has shape S.
    """
    s = np.maximum(np.sin(theta), 1e-9)[..., None]
    x0 = (z * np.cos(theta)[..., None] - level[..., None]) / s
    return _segment_area(r, x0).sum(axis=-1) * SLICE_MM / 1000.0


def _lip_width(y: np.ndarray, theta: np.ndarray, container: Container) -> np.ndarray:
    """Width b(y) of the opening at height y above its lowest point (broadcasts y against theta)."""
    radius = container.lip_radius_mm
    rise = np.maximum(radius * np.sin(theta), 1e-9)  # half the vertical extent of the tilted rim
    notch = container.spout_depth_mm * np.maximum(np.cos(theta), 0.0)  # vertical extent of the spout
    above = y - notch
    u = np.clip(1.0 - above / rise, -1.0, 1.0)
    rim = np.where(above > 0.0, 2.0 * radius * np.sqrt(1.0 - u**2), 0.0)
    rim = np.where(above >= 2.0 * rise, 0.0, rim)  # above the whole rim the opening ends
    if container.spout_depth_mm <= 0.0:
        return rim
    spout_w = container.spout_width_mm
    spout = np.where(y < notch, spout_w * y / np.maximum(notch, 1e-9), spout_w)
    spout = np.where(above >= 2.0 * rise, 0.0, spout)
    return rim + spout


def _viscous_kernel(depth: np.ndarray, run_mm: float) -> np.ndarray:
    """d/dd of the viscous flux per unit width (times nu / g) for a sheet of depth d over the lip.

    The sheet is drawn down from the pool to the edge over a run ~ the lip radius, so its driving
    slope is d / run (capped at 1, free fall): q' = g d^3 min(1, d / run) / (3 nu).
    """
    return np.where(depth < run_mm, 4.0 * depth**3 / (3.0 * run_mm), depth**2)


def _lowest_lip(container: Container, theta: np.ndarray) -> np.ndarray:
    lip_z = container.H_mm - container.spout_depth_mm
    return lip_z * np.cos(theta) - container.lip_radius_mm * np.sin(theta)


# Everything `compute_tilt_tables` reads from a container; with TABLE_FORMAT it keys the disk cache.
GEOMETRY_FIELDS = ("H_mm", "profile_mm", "spout_depth_mm", "spout_width_mm")
TABLE_FORMAT = (1, THETA_MAX_DEG, THETA_STEP_DEG, HEAD_POINTS, SLICE_MM, WIDTH_POINTS)


@cache
def tilt_tables(container: Container) -> TiltTables:
    """The tables of `container`'s geometry: from memory, else the disk cache, else computed (and stored)."""
    from pourcli.rig.sim import tablecache

    return tablecache.load_or_compute(container, compute_tilt_tables)


def compute_tilt_tables(container: Container) -> TiltTables:
    """Build the tables the simulator interpolates (a few hundred ms per container)."""
    n_slices = max(int(round(container.H_mm / SLICE_MM)), 8)
    z = (np.arange(n_slices) + 0.5) * (container.H_mm / n_slices)
    r = container.radius_at(z)
    theta_deg = np.arange(0.0, THETA_MAX_DEG + THETA_STEP_DEG / 2, THETA_STEP_DEG)
    theta = np.radians(theta_deg)
    z_lip = _lowest_lip(container, theta)
    capacity = float((np.pi * r**2).sum() * SLICE_MM / 1000.0)
    retained = np.where(theta_deg == 0.0, capacity, _volume_below(z, r, theta, z_lip))

    h_max = container.H_mm + 2.0 * container.body_radius_mm
    heads = h_max * (np.arange(HEAD_POINTS + 1) / HEAD_POINTS) ** 2
    level = z_lip[:, None] + heads[None, :]
    vol = _volume_below(z, r, np.broadcast_to(theta[:, None], level.shape), level)
    excess = np.maximum.accumulate(np.maximum(vol - retained[:, None], 0.0), axis=1)
    excess[0, 1:] = np.inf  # upright, nothing can stand above the rim
    # Strictly increasing rows so the inverse lookup is well defined.
    excess += np.arange(HEAD_POINTS + 1)[None, :] * 1e-9

    # Lip-flow integrals: for each head h_k integrate over y in [0, h_k] (midpoint rule).
    frac = (np.arange(WIDTH_POINTS) + 0.5) / WIDTH_POINTS
    y = heads[None, :, None] * frac[None, None, :]
    depth = heads[None, :, None] - y  # local head above the strip at height y
    b = _lip_width(y, theta[:, None, None], container)
    dy = heads[None, :, None] / WIDTH_POINTS
    g_in = (b * np.sqrt(2.0 * G_MM_S2 * depth) * dy).sum(axis=-1) / 1000.0
    g_visc = (b * G_MM_S2 * _viscous_kernel(depth, container.lip_radius_mm) * dy).sum(axis=-1) / 1000.0
    width = _lip_width(heads[None, :], theta[:, None], container)
    mouth_top = _mouth_top(container, theta)
    return TiltTables(
        capacity_ml=capacity,
        theta_step=THETA_STEP_DEG,
        h_max=float(h_max),
        retained=retained.tolist(),
        mouth_top=mouth_top.tolist(),
        excess=excess.tolist(),
        g_inertial=g_in.tolist(),
        g_viscous=g_visc.tolist(),
        width=width.tolist(),
    )


def _mouth_top(container: Container, theta: np.ndarray) -> np.ndarray:
    """Height of the highest point of the opening above its lowest point."""
    notch = container.spout_depth_mm * np.maximum(np.cos(theta), 0.0)
    return notch + 2.0 * container.lip_radius_mm * np.abs(np.sin(theta))


def critical_angle_deg(container: Container, volume_ml: float) -> float:
    """The tilt at which `volume_ml` first reaches the lip (the onset of flow, before capillarity)."""
    tables = tilt_tables(container)
    retained = np.array(tables.retained)
    above = np.nonzero(retained < volume_ml)[0]
    if len(above) == 0:
        return THETA_MAX_DEG
    i = int(above[0])
    if i == 0:
        return 0.0
    v0, v1 = retained[i - 1], retained[i]
    return float((i - 1 + (v0 - volume_ml) / (v0 - v1)) * tables.theta_step)
