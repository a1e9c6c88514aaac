"""`pour models` (lineage), the `--model auto` selector, the range warning and the hover detector."""

from __future__ import annotations

import json

import pytest

from pourcli.containers import load_library
from pourcli.learn import registry
from pourcli.learn.card import ModelCard, range_warning
from pourcli.learn.peephole import PouringNet
from pourcli.policy.lstm import N_FEATURES, Normalization
from pourcli.stall import StallDetector
from pourcli.task import PourTask

CUP_RANGES = {"f_total_g": [150.0, 450.0], "f_2pour_g": [30.0, 300.0], "H_mm": [90.0, 180.0],
              "kappa_per_mm": [0.022, 0.032]}


pytestmark = pytest.mark.usefixtures("home")  # no shipped models: only those saved here


def save(model_id: str, parent: str | None = None, gssp: dict | None = None, created: str = "2025-01-01") -> None:
    """A model with untrained weights: lineage and selection only read the cards."""
    norm = Normalization(mean=(0.0,) * N_FEATURES, std=(1.0,) * N_FEATURES)
    card = ModelCard(id=model_id, normalization=norm, ranges=CUP_RANGES, parent=parent, gssp=gssp or {},
                     created_at=created, training_data=[{"session": "demos", "path": None, "trials": 3}])
    registry.save_model(card, PouringNet(16, 0.5).state_dict())


def specialized(container: str, before: float, after: float | None, base: str = "M0") -> dict:
    g = {"mode": "batch", "container": container, "material": "water", "base_model": base, "iteration": 1,
         "with_demos": [], "before": {"model": base, "mu_e": before, "sigma_e": 1.0, "n": 15, "unit": "mL"}}
    if after is not None:
        g["after"] = {"model": "?", "mu_e": after, "sigma_e": 1.0, "n": 15, "unit": "mL"}
    return g


def test_lineage_is_a_tree_in_the_papers_order() -> None:
    save("M0")
    save("M1", "M0", specialized("wine-bottle", 51.2, 15.8), created="2025-01-02")
    save("M2", "M0", {**specialized("wine-bottle", 80.2, None), "mode": "gradual"}, created="2025-01-03")
    save("M3", "M2", {**specialized("wine-bottle", 80.2, 18.2), "mode": "gradual"}, created="2025-01-04")
    save("M10", "M0", specialized("blue-bottle", 55.8, 14.4), created="2025-01-05")
    save("X", "gone")  # a parent that is not in the registry: shown as a root
    tree = [(depth, e.id) for depth, e in registry.lineage()]
    assert tree == [(0, "M0"), (1, "M1"), (1, "M2"), (2, "M3"), (1, "M10"), (0, "X")]


def test_pour_models_json_and_tree(pour_cli) -> None:
    save("M0")
    save("M1", "M0", specialized("wine-bottle", 51.2, 15.8), created="2025-01-02")
    code, out, err = pour_cli("models", "--json")
    assert code == 0, err
    models = {m["id"]: m for m in json.loads(out)["models"]}
    assert models["M1"]["parent"] == "M0" and models["M1"]["depth"] == 1
    assert models["M1"]["gssp"]["container"] == "wine-bottle"
    assert models["M1"]["evaluated"]["after"]["mu_e"] == 15.8
    assert models["M0"]["ranges"] == CUP_RANGES
    code, out, err = pour_cli("models")
    assert code == 0
    lines = out.splitlines()
    m1 = next(line for line in lines if "M1" in line)
    assert "wine-bottle · water" in m1 and "15.80 mL" in m1 and "51.20 mL" in m1
    assert lines.index(next(line for line in lines if "M0" in line)) < lines.index(m1)
    assert "H 90-180 mm" in out


def test_the_selector_picks_the_specialized_model_that_beat_its_base() -> None:
    assert registry.select_model("wine-bottle", "water") == (None, "no learned model yet")
    save("M0")
    assert registry.select_model("wine-bottle", "water")[0] == "M0"
    save("M1", "M0", specialized("wine-bottle", 51.2, 15.8), created="2025-01-02")
    save("M2", "M0", specialized("wine-bottle", 51.2, 60.0), created="2025-01-03")  # worse than M0: never
    save("M3", "M0", specialized("wine-bottle", 51.2, None), created="2025-01-04")  # not evaluated: never
    save("M4", "M0", specialized("blue-bottle", 55.8, 14.4), created="2025-01-05")
    model, why = registry.select_model("wine-bottle", "water")
    assert model == "M1" and "15.80 mL vs 51.20 mL for M0" in why
    none = "M0: the base model (no model fine-tuned for red-cup · water)"
    assert registry.select_model("red-cup", "water")[1] == none
    assert registry.select_model("blue-bottle", "water")[0] == "M4"
    assert registry.select_model("red-cup", "water")[0] == "M0"
    assert registry.select_model("wine-bottle", "syrup")[0] == "M0"


def test_the_selector_keeps_to_the_rig_a_model_practised_on_and_to_a_fair_evaluation() -> None:
    """A model fine-tuned on a twin, or on another scale class, is no specialist of this rig; an
    evaluation of 3 pours ranks by luck."""
    save("M0")
    save("M1", "M0", {**specialized("red-cup", 5.0, 1.0), "twin": "tw5"}, created="2025-01-02")
    save("M2", "M0", {**specialized("red-cup", 5.0, 2.0), "scale": "lab-balance"}, created="2025-01-03")
    lucky = specialized("red-cup", 5.0, 0.5)
    lucky["after"]["n"] = lucky["before"]["n"] = 3
    save("M3", "M0", lucky, created="2025-01-04")
    model, why = registry.select_model("red-cup", "water", "ft-sensor")
    assert model == "M0"  # and it says why the specialists were passed over, not that there are none
    assert why == ("M0: the base model (of the models fine-tuned for red-cup · water, M1 practised on twin 'tw5'; "
                   "M2 practised on the lab-balance scale class; M3 evaluated on fewer than 10 pours)")
    assert registry.select_model("red-cup", "water", "lab-balance")[0] == "M2"
    assert registry.select_model("red-cup", "water", None, twin="tw5")[0] == "M1"
    for k in range(5, 10):  # a gradual run's intermediate models: never evaluated, and many
        save(f"M{k}", "M0", {**specialized("red-cup", 5.0, 1.0), "before": None, "after": None}, created="2025-01-06")
    why = registry.select_model("red-cup", "water", "ft-sensor")[1]
    assert "M5, M6, M7, M8 and 1 more not evaluated" in why
    save("M4", "M0", specialized("red-cup", 5.0, 3.0), created="2025-01-05")  # before scales were recorded
    assert registry.select_model("red-cup", "water", "ft-sensor")[0] == "M4"
    assert registry.select_model("red-cup", "water", "lab-balance")[0] == "M2"  # (2.0 beats 3.0)
    # on hardware any practised model serves, a twin's among them: GSSP on a twin is for that rig
    assert registry.select_model("red-cup", "water", None, twin=None)[0] == "M1"


def test_pour_run_picks_the_specialist_of_its_own_rig(pour_cli, workspace) -> None:
    save("M0")
    save("M2", "M0", {**specialized("red-cup", 5.0, 2.0), "scale": "lab-balance"}, created="2025-01-03")
    code, out, err = pour_cli("run", "--target", "50", "--seed", "1", "--json")
    assert code in (0, 1) and json.loads(out)["model"] == "M0", err
    code, out, err = pour_cli("run", "--target", "50", "--seed", "1", "--scale", "lab-balance", "--json")
    assert json.loads(out)["model"] == "M2" and "fine-tuned by GSSP for red-cup" in err


def test_range_warning_names_the_features_outside_and_suggests_gssp() -> None:
    lib = load_library()
    norm = Normalization(mean=(0.0,) * N_FEATURES, std=(1.0,) * N_FEATURES)
    card = ModelCard(id="M0", normalization=norm, ranges=CUP_RANGES)
    water = lib.material("water")
    inside = PourTask(lib.container("red-cup"), water, 300.0, 100.0)
    assert range_warning(card, inside) is None
    wine = PourTask(lib.container("wine-bottle"), water, 700.0, 200.0)
    warning = range_warning(card, wine)
    assert "height H 300 mm (trained on 90-180)" in warning and "initial amount 700 g" in warning
    assert "pour gssp --container wine-bottle --material water" in warning
    assert "amount to pour" not in warning
    assert range_warning(ModelCard(id="old", normalization=norm), wine) is None  # a card without ranges
    taught = ModelCard(id="M1", normalization=norm, ranges=CUP_RANGES, gssp={"container": "wine-bottle"})
    assert range_warning(taught, wine) is None  # GSSP practised this bottle (held to its parent's ranges)
    assert range_warning(taught, PourTask(lib.container("blue-bottle"), water, 700.0, 200.0)) is not None


def ticks(detector: StallDetector, angles: list[float], weights: list[float]) -> list[bool]:
    return [detector.update(a, w) for a, w in zip(angles, weights, strict=True)]


def test_hovering_near_the_target_trips_and_stays_tripped() -> None:
    d = StallDetector(target_g=100.0)
    n = 120
    out = ticks(d, [60.0] * n, [95.0] * n)  # tilted, 95 % poured, nothing more coming
    assert not any(out[:89]) and all(out[90:])
    assert d.update(0.0, 95.0)  # latched


@pytest.mark.parametrize(
    ("angles", "weights"),
    [([60.0] * 200, [float(k) for k in range(200)]),  # still pouring (1 g per tick)
     ([60.0] * 200, [2.0] * 200),  # nothing much poured yet: a slow start, not a hover
     ([60.0 - 0.2 * k for k in range(200)], [95.0] * 200),  # on its way back
     ([40.0 + 0.1 * k for k in range(200)], [95.0] * 200),  # still tilting on
     ([1.0] * 200, [95.0] * 200)],  # upright
)
def test_progress_a_slow_start_returning_or_tilting_on_is_not_hovering(angles, weights) -> None:
    assert not any(ticks(StallDetector(target_g=100.0), angles, weights))


def test_hovering_far_short_of_the_target_once_the_flow_started_trips() -> None:
    """Grains poured as water: the model eases off early, the grains stop, and it waits for nothing."""
    out = ticks(StallDetector(target_g=100.0), [76.0] * 120, [18.0] * 120)
    assert not any(out[:89]) and all(out[90:])


def test_standing_still_before_the_flow_started_trips_after_the_longer_window() -> None:
    """M0 on red beans: it halts at 79 deg, short of where the beans slide, with nothing poured."""
    d = StallDetector(target_g=30.0)
    out = ticks(d, [78.8] * 300, [0.3] * 300)
    assert not any(out[:269]) and all(out[269:])  # 4.5 s, not the 1.5 s of a hover once it flows
    assert d.window_for(0.3) == d.unstarted_window_s and d.window_for(15.0) == d.window_s


def test_a_slow_start_still_tilting_on_or_trickling_is_not_standing_still() -> None:
    creeping = [60.0 + 0.8 * k / 60 for k in range(600)]  # 0.8 deg/s for 10 s, nothing poured yet
    assert not any(ticks(StallDetector(target_g=30.0), creeping, [0.0] * 600))
    trickle = [0.5 * k / 60 for k in range(600)]  # held still, 0.5 g/s coming: under 5 g for 10 s
    assert not any(ticks(StallDetector(target_g=30.0), [78.8] * 600, trickle))


def test_tilting_on_slowly_for_the_next_avalanche_is_progress_but_not_through_angles_passed() -> None:
    """Red beans stop between avalanches: tilting on at 1.2 deg/s past the furthest angle is no hover."""
    on = [100.0 + 1.2 * k / 60 for k in range(300)]
    assert not any(ticks(StallDetector(target_g=100.0), on, [60.0] * 300))
    # Back 10 deg, up again at 4 deg/s for a second, then on at 1.2 deg/s: the same slow climb,
    # through angles already passed. Without the drop the climb is new ground, and no hover.
    climb = [100.0 + 4.0 * k / 60 for k in range(60)] + [104.0 + 1.2 * k / 60 for k in range(240)]
    back_up = [110.0 - k for k in range(10)] + climb
    assert any(ticks(StallDetector(target_g=100.0), back_up, [60.0] * len(back_up)))
    assert not any(ticks(StallDetector(target_g=100.0), climb, [60.0] * len(climb)))
    slower = [100.0 + 0.6 * k / 60 for k in range(300)]  # 0.9 deg in the window: hovering
    assert any(ticks(StallDetector(target_g=100.0), slower, [60.0] * 300))


def test_the_loop_brings_a_hovering_policy_back() -> None:
    from pourcli.control import LoopConfig, pour
    from pourcli.rig.sim import SimRig

    if not hasattr(LoopConfig(), "stall_guard"):
        pytest.skip("control.py does not plug in the hover detector yet (diff in the GSSP report)")

    class Hover:
        """Tilts until 60 % of the target is in, backs off 15 deg (the flow stops) and holds there for ever."""

        name, model_id = "hover", ""

        def reset(self, task: PourTask) -> None:
            self.target, self.peak = task.target_g, None

        def step(self, obs) -> float:
            if self.peak is None and obs.weight_g > 0.6 * self.target:
                self.peak = obs.angle_deg
            if self.peak is None:
                return 20.0
            return -20.0 if obs.angle_deg > self.peak - 15 else 0.0

    lib = load_library()
    task = PourTask(lib.container("red-cup"), lib.material("water"), 400.0, 150.0)
    with SimRig(task, seed=0) as rig:
        rig.connect()
        trial = pour(rig, Hover(), task, config=LoopConfig())
    assert trial.status == "ok", trial.status_reason
    assert trial.stall_tripped_s > 0 and trial.duration_s < 29
    with SimRig(task, seed=0) as rig:
        rig.connect()
        trial = pour(rig, Hover(), task, config=LoopConfig(stall_guard=False))
    assert trial.status == "aborted" and "timeout" in trial.status_reason
