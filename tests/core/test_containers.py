import math

import pytest

from pourcli.containers import LibraryError, load_library, rounded_fill


def test_library_has_the_papers_containers_and_materials():
    lib = load_library()
    training = [c for c in lib.containers.values() if c.training]
    assert len(training) == 9
    for cid in ("red-cup", "water-bottle", "bubble-cup", "glass", "fat-bottle", "measuring-cup",
                "wine-bottle", "blue-bottle"):
        assert lib.container(cid).evaluation
    assert lib.container("red-cup").training
    assert set(lib.materials) >= {"water", "oil", "syrup", "rice", "red-beans"}
    max_train_h = max(c.H_mm for c in training)
    max_train_d = max(c.D_mm for c in training)
    assert lib.container("wine-bottle").H_mm > 1.5 * max_train_h
    assert lib.container("blue-bottle").H_mm > 1.4 * max_train_h
    assert lib.container("wine-bottle").is_bottle and lib.container("blue-bottle").is_bottle
    assert lib.container("measuring-cup").D_mm > 1.4 * max_train_d


def test_capacity_of_a_cylinder():
    lib = load_library()
    mug = lib.container("mug")
    # a frustum r 38 -> 40 mm over 95 mm
    expected = math.pi * 95 * (38**2 + 38 * 40 + 40**2) / 3 / 1000
    assert mug.capacity_ml == pytest.approx(expected, rel=1e-4)


def test_user_library_extends_and_overrides(workspace):
    (workspace / "containers.toml").write_text(
        '[my-flask]\nH_mm = 150.0\nD_mm = 60.0\nprofile_mm = [[0, 30], [150, 30]]\n'
        '[red-cup]\nH_mm = 100.0\nD_mm = 80.0\nprofile_mm = [[0, 40], [100, 40]]\n'
    )
    lib = load_library()
    assert lib.container("my-flask").D_mm == 60.0
    assert lib.container("red-cup").H_mm == 100.0


def test_unknown_and_malformed_entries(workspace):
    with pytest.raises(LibraryError, match="unknown container 'nope'"):
        load_library().container("nope")
    (workspace / "materials.toml").write_text('[goo]\nkind = "plasma"\ndensity_g_per_ml = 1.0\n')
    with pytest.raises(LibraryError, match="goo"):
        load_library()


LIQUID = '[goo]\nname = "goo"\nkind = "liquid"\n'
CYLINDER = "[pot]\nprofile_mm = [[0, 40], [100, 40]]\n"


@pytest.mark.parametrize(("file", "text", "words"), [
    # each of these raised a Python error (TypeError, ValueError, a 98 GiB allocation) where it was used
    ("materials.toml", LIQUID + 'density_g_per_ml = "abc"\n', "density_g_per_ml must be a number from 0.005 to 25"),
    ("materials.toml", LIQUID + "density_g_per_ml = nan\n", "density_g_per_ml must be a number"),
    ("materials.toml", LIQUID + "density_g_per_ml = 1.0\nviscosity_cP = -5.0\n", "viscosity_cP must be a number"),
    ("materials.toml", LIQUID + 'density_g_per_ml = 1.0\nviscosity_cP = "x"\n', "viscosity_cP must be a number"),
    ("materials.toml", LIQUID, "needs density_g_per_ml"),
    ("materials.toml", 'goo = 3\n', "'goo' is not a table"),
    ("containers.toml", CYLINDER + "H_mm = 1e6\nD_mm = 80.0\n", "H_mm must be a number from 5 to 1000"),
    ("containers.toml", CYLINDER + "H_mm = 100.0\nD_mm = 80.0\ntraining = 1\n", "training must be true or false"),
    ("containers.toml", "[pot]\nprofile_mm = [[0, 40], [100, nan]]\nH_mm = 100.0\nD_mm = 80.0\n", "profile radii"),
])
def test_a_library_entry_off_its_ranges_is_one_clear_error(workspace, file, text, words):
    (workspace / file).write_text(text)
    with pytest.raises(LibraryError, match=words):
        load_library()


def test_a_library_file_that_is_not_text_is_one_clear_error(workspace):
    (workspace / "materials.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(LibraryError, match="materials.toml: not valid TOML"):
        load_library()


def test_a_tiny_container_has_a_default_fill_above_nothing(workspace):
    """Rounded to 10 mL, a 5 mm vial's fill was 0, and `pour run` blamed an --initial nobody gave."""
    (workspace / "containers.toml").write_text("[vial]\nH_mm = 20.0\nD_mm = 10.0\nprofile_mm = [[0, 5], [20, 5]]\n")
    vial = load_library().container("vial")
    assert 0 < vial.default_fill_ml < vial.capacity_ml
    assert load_library().container("red-cup").default_fill_ml % 10 == 0
    for fill, limit in ((0.078, 0.098), (0.0995, 0.12), (19.6, 19.9), (464.8, 581.0)):
        assert 0 < rounded_fill(fill, limit) <= limit


def test_a_tiny_container_of_grains_has_a_default_fill_too(workspace, pour_cli):
    (workspace / "containers.toml").write_text("[vial]\nH_mm = 20.0\nD_mm = 10.0\nprofile_mm = [[0, 5], [20, 5]]\n")
    code, _, err = pour_cli("run", "--container", "vial", "--material", "rice", "--target", "0.5", "--policy", "pid")
    assert "--initial" not in err, err


def test_light_grains_are_a_material(workspace):
    """Bulk densities go far below a liquid's: popped popcorn is ~0.02 g/mL."""
    (workspace / "materials.toml").write_text('[popcorn]\nname = "popcorn"\nkind = "granular"\n'
                                              "density_g_per_ml = 0.02\ngrain_d_mm = 15.0\nrepose_deg = 40.0\n"
                                              "repose_dynamic_deg = 35.0\n")
    assert load_library().material("popcorn").density_g_per_ml == 0.02
