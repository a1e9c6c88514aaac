"""Practice and GSSP end to end on the simulated rig, with a tiny model and tiny numbers."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import SMALL, practice_files

from pourcli import sessions
from pourcli.containers import load_library
from pourcli.control import LoopConfig
from pourcli.evaluate import draw_amounts
from pourcli.gssp import algorithm as gssp
from pourcli.gssp.practice import GsspError, practice_amounts
from pourcli.gssp.state import DEFAULT_EPOCHS, DEFAULT_LR, STATE_FILE, GsspConfig, Iteration, RunState
from pourcli.learn import registry
from pourcli.learn.dataset import unusable_reason
from pourcli.policy.baselines import make_baseline
from pourcli.pouring import Amounts, PourResult, PourStopped, pour_amounts, pour_and_write, result_of
from pourcli.rig.factory import RigSettings, make_rig
from pourcli.sessions import Status
from pourcli.workflow import PourRequest, build_task


def run(session: str, **kw) -> tuple[RunState, Path]:
    folder = sessions.resolve_session(session, create=True)
    state = gssp.run(gssp.start(GsspConfig(**{**SMALL, **kw}), folder), folder)
    return state, folder


def usable_practice_files(folder: Path) -> list[str]:
    """The practices fine-tuning can learn from (the tiny model may time out on one)."""
    return [name for name in practice_files(folder) if unusable_reason(sessions.read_trial(folder / name)) is None]


def test_batch_fine_tunes_once_and_compares_on_the_same_amounts(base: str) -> None:
    state, folder = run("b", mode="batch", n=4)
    doc = gssp.report(state, folder)
    assert doc["base_model"] == "M0" and doc["new_model"] == "M1" and doc["models_made"] == ["M1"]
    assert len(practice_files(folder)) == 4
    before, after = state.before.pours, state.after.pours
    assert [(p.initial, p.target, p.seed) for p in before] == [(p.initial, p.target, p.seed) for p in after]
    assert doc["before"]["n"] == doc["after"]["n"] == 2 and doc["after"]["model"] == "M1"
    card = registry.load_model("M1").card
    assert card.parent == "M0"
    assert card.gssp["mode"] == "batch" and card.gssp["container"] == "red-cup" and card.gssp["n_practices"] == 4
    assert card.gssp["after"]["mu_e"] == pytest.approx(doc["after"]["mu_e"])
    assert [d["session"] for d in card.training_data] == ["b"] and card.gssp["rehearsal_demos"] == 0
    assert sorted(card.training_data[0]["trials"]) == usable_practice_files(folder)
    assert doc["plan"] == "random" and doc["rehearse"] is False and doc["eval_guard"] is False
    for ev in (doc["before"], doc["after"]):
        assert ev["scored_against"] == "truth"
        assert {"n_timed_out", "n_guard_tripped", "n_stall_tripped", "mu_e_scale"} <= set(ev)
        assert ev["n_timed_out"] == sum(p.timed_out for p in (before if ev is doc["before"] else after))
    trial = sessions.read_trial(folder / practice_files(folder)[0])
    assert trial.kind == "practice" and trial.model == "M0" and trial.guard is True
    evals = [t for t in sessions.session_trials(folder) if t.kind == "eval"]
    assert len(evals) == 4 and not any(t.guard for t in evals)  # evaluated as `pour eval` does: guard off
    json.dumps(doc, allow_nan=False)


def test_gradual_stops_at_once_when_the_practices_are_under_the_threshold(base: str) -> None:
    state, folder = run("g", mode="gradual", n=3, threshold=1e6, max_iterations=3)
    assert state.converged and len(state.iterations) == 1
    assert state.new_model == "M0" and state.models_made == []
    assert not registry.model_exists("M1")
    assert state.after.pours == state.before.pours  # no new model: nothing to pour again
    assert len(sessions.list_trials(folder)) == 3 + 2


def test_gradual_fine_tunes_the_current_model_on_all_practices_so_far(base: str) -> None:
    state, folder = run("g", mode="gradual", n=3, threshold=0.001, max_iterations=2)
    doc = gssp.report(state, folder)
    assert not doc["converged"]
    # two fine-tunes, then a last round that measures the last model made
    assert [(it["model"], it["fine_tuned"], it["n"]) for it in doc["iterations"]] == [
        ("M0", "M1", 3), ("M1", "M2", 3), ("M2", None, 3)]
    assert all(it["mean_error"] > 0 for it in doc["iterations"])
    assert state.iterations[0].requirements != state.iterations[1].requirements  # new random requirements
    m2 = registry.load_model("M2").card
    assert m2.parent == "M1" and m2.gssp["iteration"] == 2 and m2.gssp["n_practices"] == 6
    assert not registry.model_exists("M3")  # the last round fine-tunes nothing
    # above the threshold to the end: the run ends with the model whose round erred least
    least = min(reversed(doc["iterations"]), key=lambda it: it["mean_error"])["model"]
    assert doc["new_model"] == doc["after"]["model"] == least
    others = {"M1", "M2"} - {least}
    assert all(registry.load_model(m).card.gssp.get("after") is None for m in others)  # only the final is evaluated


def test_a_run_finished_by_an_earlier_version_is_not_carried_on(base: str) -> None:
    """Before the last measuring round, a gradual run ended after max_iterations rounds: resumed, it is done."""
    state, folder = run("old", mode="gradual", n=3, threshold=0.001, max_iterations=1)
    raw = json.loads((folder / STATE_FILE).read_text())
    raw["iterations"] = raw["iterations"][:1]  # as the earlier version stored it: one round, fine-tuned
    (folder / STATE_FILE).write_text(json.dumps(raw))
    trials = len(sessions.list_trials(folder))
    again = gssp.run(gssp.resume(folder), folder)
    assert again.done and len(again.iterations) == 1 and len(sessions.list_trials(folder)) == trials
    assert again.after.model == raw["after"]["model"]  # not evaluated again


def _gradual_state(errors: list[float | None], converged: bool = False, max_iterations: int = 2) -> RunState:
    """A gradual run's state whose rounds erred `errors`, each round's model fine-tuned into the next."""
    config = GsspConfig(**SMALL, mode="gradual", n=3, threshold=5.0, max_iterations=max_iterations).check()
    done = [PourResult(300.0, 100.0, 100.0, 5.0, Status.OK, "", "mL", 0, "t.h5")] * 3  # every round's practices in
    rounds = [Iteration(k + 1, "M0" if k == 0 else f"M{k}", [], list(done), mean_error=e,
                        fine_tuned=f"M{k + 1}" if k < max_iterations else None, fine_tune_done=k < max_iterations)
              for k, e in enumerate(errors)]
    if rounds and converged:
        rounds[-1].fine_tuned, rounds[-1].fine_tune_done = None, False
    return RunState(config, rounds, converged=converged)


def test_a_gradual_run_above_the_threshold_ends_with_the_model_that_erred_least() -> None:
    assert _gradual_state([20.0, 6.5, 9.0]).new_model == "M1"  # M2, the last made, erred more than M1
    assert _gradual_state([20.0, 9.0, 6.5]).new_model == "M2"
    assert _gradual_state([6.0, 9.0, 7.0]).new_model == "M0"  # no fine-tune helped: the base model
    assert _gradual_state([9.0, 6.5, 6.5]).new_model == "M2"  # a tie: the later model
    assert _gradual_state([20.0, None, 9.0]).new_model == "M2"  # a round without a result never wins
    assert _gradual_state([20.0, 6.5, None]).new_model == "M1"  # (stored as null: the last round is in all the same)
    # while rounds remain, and once the threshold is met, it is the last model made
    assert _gradual_state([20.0, 6.5]).new_model == "M2" == _gradual_state([20.0, 6.5]).current_model
    assert _gradual_state([20.0, 9.0, 4.0], converged=True).new_model == "M2"
    batch = RunState(GsspConfig(**SMALL, mode="batch", n=3).check(),
                     [Iteration(1, "M0", [], mean_error=3.0, fine_tuned="M1", fine_tune_done=True)])
    assert batch.new_model == "M1"


class StopAfter(gssp.Listener):
    def __init__(self, pours: int) -> None:
        self.left = pours

    def pour_done(self, record: PourResult, done: int, total: int) -> None:
        self.left -= 1
        if self.left == 0:
            raise PourStopped("test: stop")


def test_an_interrupted_run_resumes_without_pouring_again(base: str) -> None:
    folder = sessions.resolve_session("r", create=True)
    config = GsspConfig(**SMALL, mode="batch", n=4)
    with pytest.raises(PourStopped):
        gssp.run(gssp.start(config, folder), folder, StopAfter(2 + 2))  # before-eval (2) + 2 practices
    assert len(practice_files(folder)) == 2
    stored = gssp.resume(folder)
    assert len(stored.iterations[0].pours) == 2 and stored.before is not None and len(stored.before.pours) == 2
    poured_before = {p.name for p in sessions.list_trials(folder)}
    state = gssp.run(gssp.start(config, folder), folder)  # the same request continues the stored run
    assert state.done and state.new_model == "M1"
    new = [p.name for p in sessions.list_trials(folder) if p.name not in poured_before]
    assert sorted(n.split("-")[1] for n in new) == ["eval.h5", "eval.h5", "practice.h5", "practice.h5"]
    assert gssp.run(gssp.resume(folder), folder).done  # a finished run pours nothing more
    assert len(sessions.list_trials(folder)) == len(poured_before) + 4


class StopTrainingAt(gssp.Listener):
    def __init__(self, epoch: int) -> None:
        self.epoch = epoch

    def fine_tune(self, parent, model_id, n_trials, epochs):
        def on_epoch(report) -> None:
            if report.epoch == self.epoch:
                raise KeyboardInterrupt

        return on_epoch


def test_a_fine_tune_interrupted_is_trained_again_whole_when_the_run_resumes(base: str) -> None:
    folder = sessions.resolve_session("ft", create=True)
    config = GsspConfig(**{**SMALL, "epochs": 6}, mode="batch", n=3)
    with pytest.raises(PourStopped, match="interrupted at epoch [12] of 6"):
        gssp.run(gssp.start(config, folder), folder, StopTrainingAt(2))
    partial = gssp.resume(folder).iterations[0]
    assert partial.fine_tuned == "M1" and not partial.fine_tune_done
    assert registry.load_model("M1").card.epochs_run < 6  # the model so far is kept
    state = gssp.run(gssp.resume(folder), folder)
    assert state.done and state.new_model == "M2" and state.after.model == "M2"
    assert registry.load_model("M2").card.epochs_run == 6 and not registry.load_model("M2").card.metrics["interrupted"]


def test_a_model_trained_before_the_state_said_so_is_not_trained_again(base: str) -> None:
    state, folder = run("t", mode="batch", n=3)
    raw = json.loads((folder / STATE_FILE).read_text())
    raw["iterations"][0]["fine_tune_done"] = False  # as if killed between saving M1 and the state
    raw["after"], raw["done"] = None, False
    (folder / STATE_FILE).write_text(json.dumps(raw))
    again = gssp.run(gssp.resume(folder), folder)
    assert again.new_model == "M1" and not registry.model_exists("M2")


def test_a_model_saved_meanwhile_under_the_planned_id_moves_the_run_to_the_next(base: str) -> None:
    """Another run in the workspace saves its model under the id this one planned: this one's is the
    next free id, and the state, the report and the evaluation after all name it."""
    class OtherRunSaves(gssp.Listener):
        def fine_tune(self, parent: str, model_id: str, n_trials: int, epochs: int):
            def on_epoch(_report: object) -> None:
                if not registry.model_exists(model_id):
                    m0 = registry.load_model("M0")
                    registry.save_model(replace(m0.card, id=model_id), m0.state_dict)
            return on_epoch

    folder = sessions.resolve_session("taken", create=True)
    state = gssp.run(gssp.start(GsspConfig(**SMALL, mode="batch", n=4), folder), folder, OtherRunSaves())
    doc = gssp.report(state, folder)
    assert state.iterations[0].fine_tuned == doc["new_model"] == doc["after"]["model"] == "M2"
    assert registry.load_model("M2").card.parent == "M0" and registry.load_model("M1").card.parent is None


def test_each_mode_fine_tunes_on_its_own_schedule(base: str) -> None:
    """Batch 240 epochs at 3e-3, gradual 300 at 1e-3, unless asked; the run state keeps what was used,
    and a state stored before the rate was recorded goes on at the 1e-3 every fine-tune used then."""
    plain = {k: v for k, v in SMALL.items() if k != "epochs"}
    for mode in ("batch", "gradual"):
        config = GsspConfig(**plain, mode=mode, n=4).check()
        assert (config.epochs, config.lr) == (DEFAULT_EPOCHS[mode], DEFAULT_LR[mode])
    assert DEFAULT_EPOCHS["batch"] < DEFAULT_EPOCHS["gradual"] and DEFAULT_LR["batch"] > DEFAULT_LR["gradual"]
    asked = GsspConfig(**plain, mode="batch", n=4, epochs=7, lr=5e-4).check()
    assert (asked.epochs, asked.lr) == (7, 5e-4)
    folder = sessions.resolve_session("sched", create=True)
    gssp.start(GsspConfig(**SMALL, mode="batch", n=4), folder)
    raw = json.loads((folder / STATE_FILE).read_text())
    assert (raw["config"]["epochs"], raw["config"]["lr"]) == (SMALL["epochs"], DEFAULT_LR["batch"])
    del raw["config"]["lr"]
    (folder / STATE_FILE).write_text(json.dumps(raw))
    assert gssp.resume(folder).config.lr == 1e-3


def test_a_session_with_another_run_is_refused(base: str) -> None:
    folder = sessions.resolve_session("x", create=True)
    gssp.start(GsspConfig(**SMALL, mode="batch", n=4), folder)
    with pytest.raises(GsspError, match="another GSSP run"):
        gssp.start(GsspConfig(**{**SMALL, "container": "mug"}, mode="batch", n=4), folder)


def test_fine_tuning_with_demos_records_them(base: str, tiny_model: Path) -> None:
    demos = tiny_model.parent.parent / "sessions" / "demos"
    state, folder = run("d", mode="batch", n=3, eval_pours=0, with_demos=(str(demos),))
    card = registry.load_model(state.new_model).card
    assert card.gssp["with_demos"] == [str(demos)]
    assert {d["session"] for d in card.training_data} == {"d", "demos"}
    assert card.metrics["n_train"] + card.metrics["n_val"] == len(usable_practice_files(folder)) + 5


def test_practice_amounts_are_seeded_and_apart_from_the_evaluation_amounts() -> None:
    lib = load_library()
    c, m = lib.container("wine-bottle"), lib.material("water")
    a = practice_amounts(c, m, 10, seed=0, iteration=1)
    assert a == practice_amounts(c, m, 10, seed=0, iteration=1)
    assert a != practice_amounts(c, m, 10, seed=0, iteration=2)
    assert all(x.initial > x.target > 0 for x in a)
    assert not set(a) & set(draw_amounts(c, m, 10, 0))


@pytest.mark.parametrize(
    ("kw", "message"),
    [({"mode": "fast"}, "unknown --mode"), ({"n": 1}, "--n must be between 2 and"),
     ({"threshold": -1.0}, "--threshold"), ({"epochs": 0}, "--epochs")],
)
def test_bad_configs_are_bad_input(kw: dict, message: str) -> None:
    with pytest.raises(GsspError, match=message):
        GsspConfig(**{**SMALL, "mode": "batch", "n": 4, **kw}).check()


def test_a_base_model_that_cannot_pour_is_a_clear_error(base: str) -> None:
    """Practices that all timed out leave nothing to fine-tune on: one clear error, not a crash."""
    folder = sessions.resolve_session("z", create=True)
    task = build_task(PourRequest(100, initial=300))
    records = []
    for k in range(2):
        trial = pour_and_write(make_rig(RigSettings(), task, k), make_baseline("switch-slow"), task, folder,
                               loop=LoopConfig(timeout_s=0.3), kind="practice", seed=k)
        assert trial.status == "aborted" and trial.timed_out
        records.append(result_of(trial, "mL", Amounts(300, 100)))
    state = gssp.start(GsspConfig(**{**SMALL, "eval_pours": 0}, mode="batch", n=2), folder)
    state.iterations.append(Iteration(1, "M0", [Amounts(300, 100)] * 2, records))
    state.save(folder)
    with pytest.raises(GsspError, match="only 0 of 2 practices finished normally"):
        gssp.run(gssp.resume(folder), folder)


def test_cli_gssp_json_and_practice(base: str, pour_cli) -> None:
    code, out, err = pour_cli("gssp", "--mode", "batch", "--container", "red-cup", "--n", "3", "--epochs", "2",
                              "--eval-pours", "2", "--session", "cli", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc.keys() >= {"base_model", "new_model", "before", "after"}
    assert doc["before"].keys() >= {"mu_e", "sigma_e", "n"} and doc["after"]["n"] == 2
    code, out, err = pour_cli("gssp", "--resume", "cli", "--mode", "batch", "--n", "3", "--json")  # as it started
    assert code == 0 and json.loads(out)["new_model"] == doc["new_model"]
    code, out, err = pour_cli("practice", "--n", "2", "--container", "red-cup", "--seed", "3", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["n"] == 2 and len(doc["practices"]) == 2 and doc["model"] == "M0"
    assert all(Path(p["trial"]).is_absolute() and Path(p["trial"]).is_file() for p in doc["practices"])
    assert doc["mu_e"] == pytest.approx(np.mean([abs(p["error"]) for p in doc["practices"]]))
    code, out, err = pour_cli("practice", "--amounts", "300:100", "--container", "red-cup")
    assert code == 0 and "mean error" in out and "practice 1: initial 300" in err
    # no evaluation: said so, and never "scored against the scale" on a rig that knows the truth
    code, out, err = pour_cli("gssp", "--mode", "batch", "--container", "red-cup", "--n", "3", "--epochs", "2",
                              "--eval-pours", "0", "--session", "noeval")
    assert code == 0 and "before (M0): not evaluated (--eval-pours 0)" in out and "scale)" not in out, err
    doc = json.loads(pour_cli("gssp", "--resume", "noeval", "--json")[1])
    assert doc["before"]["n"] == 0 and doc["before"]["scored_against"] == "truth"


@pytest.mark.parametrize(
    ("args", "words"),
    [(["gssp", "--mode", "fast"], "unknown --mode"), (["gssp", "--container", "vase"], "vase"),
     (["gssp", "--resume", "nowhere"], "no session"), (["practice", "--amounts", "100:300"], "below"),
     (["practice", "--amounts", "abc"], "INITIAL:TARGET"), (["practice", "--model", "M9"], "no model"),
     (["practice", "--plan", "clever"], "unknown --plan"), (["gssp", "--plan", "clever"], "unknown --plan"),
     (["practice", "--plan", "active", "--amounts", "300:100"], "leave out --plan"),
     (["practice", "--n", "2", "--amounts", "300:100"], "leave out --n"),
     (["practice", "--amounts", ""], "at least one"),
     (["practice", "--amounts", "300:500"], "--amounts 300:500: the target 500 mL must be below"),
     (["gssp", "--mode", "batch", "--threshold", "5"], "--threshold applies to --mode gradual"),
     (["gssp", "--mode", "batch", "--max-iterations", "2", "--threshold", "5"],
      "--threshold and --max-iterations apply to --mode gradual")],
)
def test_cli_bad_input_is_one_line_and_exit_2(pour_cli, args: list[str], words: str) -> None:
    code, out, err = pour_cli(*args)
    assert code == 2, err
    assert words in err and len(err.strip().splitlines()) == 1 and out == ""


@pytest.mark.parametrize(("args", "words"), [
    (["--container", "blue-bottle"], "--container blue-bottle contradicts the run being resumed (red-cup)"),
    (["--mode", "gradual"], "--mode gradual contradicts the run being resumed (batch)"),
    (["--n", "4"], "--n 4 contradicts the run being resumed (3)"),
    (["--model", "M7"], "--model M7 contradicts the run being resumed (M0)"),
    (["--epochs", "9"], "--epochs 9 contradicts the run being resumed (2)"),
    (["--rehearse"], "--rehearse on contradicts the run being resumed (off)"),
    (["--with-demos", "demos"], "--with-demos"),
    (["--session", "another"], "--session"),
])
def test_an_option_that_contradicts_the_run_being_resumed_is_refused(pour_cli, workspace, args, words) -> None:
    folder = sessions.resolve_session("held", create=True)
    sessions.resolve_session("demos", create=True)
    gssp.start(GsspConfig(mode="batch", container="red-cup", material="water", base_model="M0", n=3, epochs=2),
               folder)
    code, out, err = pour_cli("gssp", "--resume", "held", *args)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert list(folder.glob("*.h5")) == []  # nothing was poured


@pytest.mark.parametrize(("content", "words"), [(b"[]", "not a GSSP run state"), (b'"text"', "not a GSSP run state"),
                                                (b"\xff\xfe", "unreadable GSSP run state"),
                                                (b"{", "unreadable GSSP run state"),
                                                (b'{"schema": "pourcli.gssp/1", "config": "x"}', "malformed")])
def test_a_broken_run_state_is_one_line_and_exit_2(pour_cli, workspace, content: bytes, words: str) -> None:
    folder = sessions.resolve_session("broken", create=True)
    (folder / STATE_FILE).write_bytes(content)
    code, out, err = pour_cli("gssp", "--resume", "broken", "--json")
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1
    assert json.loads(out)["exit_code"] == 2


@pytest.mark.slow
def test_gradual_gssp_on_the_wine_bottle_from_a_far_start() -> None:
    """The shipped M0 far outside its training range (a tall bottle): GSSP runs through and records it.

    The threshold is set below what M0 reaches there, so that gradual GSSP must fine-tune (on the
    honest rig M0's wine-bottle practices come out near 17 mL, under the paper's default threshold).
    """
    state, folder = run("w", mode="gradual", container="wine-bottle", n=5, threshold=1.0, max_iterations=2,
                        epochs=20, eval_pours=5)
    assert state.done
    doc = gssp.report(state, folder)
    assert doc["base_model"] == "M0" and doc["new_model"] not in (None, "M0")
    assert doc["before"]["mu_e"] > 5  # unaccustomed: M0 pours it worse than the red cup
    assert 1 <= len(doc["iterations"]) <= 3
    card = registry.load_model(doc["new_model"]).card
    assert card.parent in ("M0", *doc["models_made"]) and card.gssp["container"] == "wine-bottle"


def test_rehearsal_adds_as_many_of_the_base_models_demos_as_usable_practices(base: str) -> None:
    state, folder = run("rh", mode="batch", n=3, rehearse=True)
    card = registry.load_model(state.new_model).card
    usable = usable_practice_files(folder)
    assert [d["session"] for d in card.training_data] == ["rh", "demos"]  # the tiny model's 5 demos
    assert len(card.training_data[1]["trials"]) == card.gssp["rehearsal_demos"] == min(len(usable), 5)


def test_rehearsal_without_the_demos_is_refused_before_anything_is_poured(base: str, home: Path, pour_cli) -> None:
    card_file = home / "models" / base / "card.json"
    card = json.loads(card_file.read_text())
    card_file.write_text(json.dumps({**card, "training_data": [{"session": "gone", "path": "/nowhere/gone",
                                                                  "trials": ["0001-demo.h5"]}],
                                     "recipe": ["pour record --n 5 --session gone"]}))
    code, out, err = pour_cli("gssp", "--mode", "batch", "--n", "3", "--rehearse", "--session", "nodemos")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "--rehearse" in err and "session gone" in err and "pour record --n 5 --session gone" in err
    assert not (home / "sessions" / "nodemos").exists()
    # a run that was started while they were there stops at its fine-tune, its practices kept
    folder = sessions.resolve_session("later", create=True)
    state = gssp.start(GsspConfig(**SMALL, mode="batch", n=2), folder)
    state.config = replace(state.config, rehearse=True)
    with pytest.raises(GsspError, match="none of M0's demonstrations"):
        gssp.run(state, folder)
    assert len(practice_files(folder)) == 2


def test_the_active_plan_picks_each_practice_from_those_before_it(base: str) -> None:
    state, folder = run("a", mode="gradual", n=3, threshold=0.001, max_iterations=2, plan="active")
    doc = gssp.report(state, folder)
    assert doc["plan"] == "active" and registry.load_model("M2").card.gssp["plan"] == "active"
    reqs = [a for it in state.iterations for a in it.requirements]
    assert len(reqs) == 9 and len(set(reqs)) == 9  # two fine-tunes: three rounds
    for it in state.iterations:
        assert [(p.initial, p.target) for p in it.pours] == [(a.initial, a.target) for a in it.requirements]
    # the same run again, stopped after its first two practices and resumed, practises the same amounts
    again = sessions.resolve_session("a2", create=True)
    config = GsspConfig(**SMALL, mode="gradual", n=3, threshold=0.001, max_iterations=2, plan="active")
    with pytest.raises(PourStopped):
        gssp.run(gssp.start(config, again), again, StopAfter(2 + 2))
    assert gssp.resume(again).iterations[0].requirements == state.iterations[0].requirements[:2]
    resumed = gssp.run(gssp.resume(again), again)
    assert [a for it in resumed.iterations for a in it.requirements][:3] == reqs[:3]


def test_an_unknown_plan_is_bad_input(base: str) -> None:
    with pytest.raises(GsspError, match="unknown --plan 'clever'"):
        GsspConfig(**SMALL, mode="batch", n=4, plan="clever").check()


def test_pour_practice_with_the_active_plan(base: str, pour_cli) -> None:
    code, out, err = pour_cli("practice", "--n", "3", "--plan", "active", "--seed", "2", "--session", "pa", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["plan"] == "active" and len(doc["practices"]) == 3 and doc["n_timed_out"] >= 0
    amounts = {(p["initial"], p["target"]) for p in doc["practices"]}
    assert len(amounts) == 3
    code, out, _ = pour_cli("practice", "--n", "3", "--plan", "active", "--seed", "2", "--session", "pb", "--json")
    assert {(p["initial"], p["target"]) for p in json.loads(out)["practices"]} == amounts  # seeded


@pytest.mark.slow
def test_batch_gssp_on_the_wine_bottle_leaves_no_pour_hanging() -> None:
    """The shipped M0 and the model batch GSSP makes from it start and finish every evaluation pour,
    guard off, on two sets of amounts; the practices too."""
    state, folder = run("w", mode="batch", container="wine-bottle", n=36, eval_pours=10)
    doc = gssp.report(state, folder)
    assert doc["new_model"] != "M0" and doc["after"]["scored_against"] == "truth"
    assert doc["before"]["n_timed_out"] == doc["after"]["n_timed_out"] == 0
    assert not any(p.timed_out for p in state.iterations[0].pours)
    lib = load_library()
    c, m = lib.container("wine-bottle"), lib.material("water")
    again = pour_amounts(registry.load_model(doc["new_model"]).policy(), c, m, draw_amounts(c, m, 10, seed=1),
                         [1000 + k for k in range(10)], session=folder, kind="eval", loop=LoopConfig(guard=False))
    assert not any(p.timed_out for p in again)


def test_a_session_another_process_runs_gssp_in_is_refused_and_left_alone(home: Path, pour_cli) -> None:
    """Two `pour gssp` in one session each kept their own state: one run's practices and model were orphaned."""
    from pourcli import file_lock

    folder = sessions.resolve_session("g", create=True)
    state = gssp.start(GsspConfig(**SMALL, mode="batch", n=2), folder)
    before = (folder / STATE_FILE).read_text()
    with file_lock.exclusive(folder / gssp.LOCK_FILE):  # as the other process does while it runs
        with pytest.raises(GsspError, match="session g is in use by another pour gssp"):
            gssp.run(state, folder)
        code, _, err = pour_cli("gssp", "--resume", "g")
        assert code == 2 and "in use by another pour gssp" in err and len(err.strip().splitlines()) == 1
        with pytest.raises(GsspError, match="in use by another pour gssp"):
            gssp.start(GsspConfig(**SMALL, mode="batch", n=2), folder)
    assert (folder / STATE_FILE).read_text() == before and not sessions.list_trials(folder)


def test_resuming_through_a_link_to_another_session_is_refused(home: Path, pour_cli) -> None:
    folder = sessions.resolve_session("g", create=True)
    gssp.start(GsspConfig(**SMALL, mode="batch", n=2), folder)
    (home / "sessions" / "alias").symlink_to("g")
    code, _, err = pour_cli("gssp", "--resume", "alias")
    assert code == 2 and "session 'alias' is a symbolic link" in err and len(err.strip().splitlines()) == 1
