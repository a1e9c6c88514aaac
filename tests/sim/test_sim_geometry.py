"""Tilt tables: capacity, critical-angle ordering, q ~ h^1.5..h^2, caching."""

import math

import numpy as np
import pytest

from pourcli.containers import Container, load_library
from pourcli.rig.sim import critical_angle_deg, tilt_tables


@pytest.fixture(scope="module")
def lib():
    return load_library()


def test_capacity_matches_the_profile(lib):
    for cid in ("red-cup", "wine-bottle", "measuring-cup"):
        c = lib.container(cid)
        assert tilt_tables(c).capacity_ml == pytest.approx(c.capacity_ml, rel=0.01)


def test_upright_cylinder_matches_the_closed_form():
    # Tilted cylinder, bottom still covered: V_s = pi R^2 (H - R tan theta).
    c = Container("cyl", "cyl", 100.0, 80.0, ((0.0, 40.0), (100.0, 40.0)))
    tables = tilt_tables(c)
    for theta in (10.0, 30.0, 50.0):
        exact = math.pi * 40.0**2 * (100.0 - 40.0 * math.tan(math.radians(theta))) / 1000.0
        assert tables.retained_ml(theta) == pytest.approx(exact, rel=0.01)


def test_part_full_pours_later_than_full(lib):
    c = lib.container("red-cup")
    cap = tilt_tables(c).capacity_ml
    angles = [critical_angle_deg(c, f * cap) for f in (0.95, 0.7, 0.4)]
    assert angles == sorted(angles) and angles[0] + 15 < angles[-1]


def test_tall_narrow_bottle_pours_later_than_a_cup_at_the_same_fill(lib):
    for fill in (0.5, 0.8):
        cup = lib.container("red-cup")
        bottle = lib.container("wine-bottle")
        cup_angle = critical_angle_deg(cup, fill * tilt_tables(cup).capacity_ml)
        bottle_angle = critical_angle_deg(bottle, fill * tilt_tables(bottle).capacity_ml)
        assert bottle_angle > cup_angle + 15


def test_bottles_reach_past_90_degrees(lib):
    bottle = lib.container("wine-bottle")
    assert critical_angle_deg(bottle, 0.3 * tilt_tables(bottle).capacity_ml) > 90
    assert tilt_tables(bottle).retained_ml(150) == pytest.approx(0.0, abs=1.0)


def test_lip_flow_grows_like_h_to_the_1_5_to_2(lib):
    tables = tilt_tables(lib.container("red-cup"))
    heads = np.array([2.0, 4.0, 8.0, 12.0])
    q = np.array([tables.inertial_ml_s(60.0, h) for h in heads])
    slope = np.polyfit(np.log(heads), np.log(q), 1)[0]
    assert 1.5 <= slope <= 2.05


def test_head_inverts_the_excess_volume(lib):
    tables = tilt_tables(lib.container("glass"))
    # 10 mL above the lip of a 70 mm glass at 60 deg: about 10 mL / (surface area ~ 45 cm^2) ~ 2 mm.
    h = tables.head_mm(60.0, 10.0)
    assert 1.0 < h < 4.0
    assert tables.head_mm(60.0, 20.0) > h
    assert tables.head_mm(60.0, 0.0) == 0.0


def test_tables_are_cached_per_container(lib):
    c = lib.container("jar")
    assert tilt_tables(c) is tilt_tables(c)  # the same object: computed once
