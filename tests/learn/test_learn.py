"""Datasets from trials, training, fine-tuning, the model registry and `pour train`."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from pourcli import sessions
from pourcli.gssp.state import DEFAULT_EPOCHS, DEFAULT_LR
from pourcli.learn import card as card_mod
from pourcli.learn.card import ModelCard
from pourcli.learn.dataset import (
    GUARD_TICK_WEIGHT,
    fit_normalization,
    held,
    pad,
    split,
    static_ranges,
    trial_sequence,
    unusable_reason,
)
from pourcli.learn.peephole import PouringNet
from pourcli.learn.registry import (
    DEFAULT_MODEL_ID,
    ModelError,
    ModelIdTaken,
    lineage,
    list_models,
    load_model,
    save_model,
)
from pourcli.learn.rehearsal import demo_files, rehearsal_demos
from pourcli.learn.train import (
    FINE_TUNE_EPOCHS,
    FINE_TUNE_LR,
    FINE_TUNE_PATIENCE,
    SCRATCH_LR,
    TrainConfig,
    fine_tune,
    fit,
    provenance,
    train_model,
)
from pourcli.policy.lstm import N_FEATURES, Normalization


def pour_trial(rng: np.random.Generator, *, H: float = 120.0, D: float = 80.0, kind: str = "demo",
               container: str = "cup", material: str = "water", rig: str = "sim") -> sessions.Trial:
    """A tiny analytic pour: tilt at a speed set by the amount to pour, hold, return; flow past 40 deg."""
    poured = float(rng.uniform(60, 250))
    speed = 30.0 + poured / 10.0  # deg/s: bigger pours tilt faster
    up = int(60 * 80 / speed)
    hold = int(poured / 4)
    angle = np.concatenate([np.linspace(0, 80, up), np.full(hold, 80.0), np.linspace(80, 0, up)])
    flow = np.clip(angle - 40, 0, None)
    weight = np.cumsum(flow) * poured / flow.sum()
    settle = 30
    angle = np.concatenate([angle, np.zeros(settle)])
    weight = np.concatenate([weight, np.full(settle, weight[-1])])
    n = len(angle)
    return sessions.Trial(
        kind=kind,
        rig=rig,
        container=container,
        H_mm=H,
        D_mm=D,
        material=material,
        density_g_per_ml=1.0,
        initial_g=400.0,
        target_g=poured - 5.0,
        poured_g=poured,
        policy="human",
        model="",
        seed=0,
        started_at=sessions.now_iso(),
        duration_s=n / 60,
        status="ok",
        status_reason="",
        t_s=np.arange(n) / 60,
        angle_deg=angle,
        weight_tick_g=weight,
        weight_g=weight,
        omega_model_deg_s=np.full(n, np.nan),
        omega_cmd_deg_s=np.gradient(angle) * 60,
        weight_raw_g=weight,
        weight_raw_t_s=np.arange(n) / 60,
        pour_ticks=n - settle,
    )


def demo_session(home: Path, n: int = 12, seed: int = 0, name: str = "demos", **kw: float | str) -> Path:
    rng = np.random.default_rng(seed)
    folder = home / "sessions" / name
    for _ in range(n):
        sessions.write_trial(folder, pour_trial(rng, **kw))
    return folder


def test_sequence_uses_the_outcome_and_only_the_pour_ticks() -> None:
    trial = pour_trial(np.random.default_rng(0))
    seq = trial_sequence(trial)
    ticks = trial.pour_ticks
    assert seq.x.shape == (ticks - 1, 6)
    assert np.all(seq.x[:, 3] == trial.poured_g) and trial.poured_g != trial.target_g
    np.testing.assert_array_equal(seq.x[:, 2:], np.tile([400.0, trial.poured_g, 120.0, 2 / 80.0], (ticks - 1, 1)))
    np.testing.assert_allclose(seq.y, (trial.angle_deg[1:ticks] - trial.angle_deg[: ticks - 1]) * 60)
    np.testing.assert_array_equal(seq.x[:, 0], trial.angle_deg[: ticks - 1])
    trial.pour_ticks = None
    assert len(trial_sequence(trial)) == trial.n_ticks - 1  # without the attribute: all ticks


def test_a_fine_tune_sequence_holds_the_container_as_the_policy_does() -> None:
    seq = trial_sequence(pour_trial(np.random.default_rng(4), H=300.0, D=50.0, kind="practice"))
    ranges = {"f_total_g": [100.0, 200.0], "f_2pour_g": [10.0, 20.0], "H_mm": [90.0, 180.0],
              "kappa_per_mm": [0.02, 0.03]}
    x = held(seq, ranges).x
    np.testing.assert_array_equal(x[:, :2], seq.x[:, :2])  # theta and f as they were
    np.testing.assert_array_equal(x[:, 2:], np.tile([200.0, seq.x[0, 3], 180.0, 0.03], (len(seq), 1)))


def test_a_practice_teaches_the_commands_sent_a_demo_the_motion() -> None:
    """A robot pour's outcome was produced by its commands; the motion lags them (it would teach waiting)."""
    practice = pour_trial(np.random.default_rng(0), kind="practice")
    ticks = practice.pour_ticks
    practice.omega_cmd_deg_s = np.roll(practice.omega_cmd_deg_s, -3)  # commands lead the motion
    np.testing.assert_array_equal(trial_sequence(practice).y, practice.omega_cmd_deg_s[: ticks - 1])
    demo = replace(practice, kind="demo")
    np.testing.assert_allclose(trial_sequence(demo).y, np.diff(demo.angle_deg[:ticks]) * 60)
    practice.omega_cmd_deg_s[5] = np.nan  # no usable command record: the motion
    np.testing.assert_allclose(trial_sequence(practice).y, np.diff(practice.angle_deg[:ticks]) * 60)


def test_a_practice_on_the_sim_teaches_the_start_it_commanded(tmp_path: Path) -> None:
    """The motor lags its commands: at the start the container moves slower than the robot told it to,
    so the motion would teach a later, slower start at every round of GSSP; the practice teaches the
    start it commanded."""
    from pourcli.control import LoopConfig
    from pourcli.policy.baselines import make_baseline
    from pourcli.pouring import pour_and_write
    from pourcli.rig.factory import RigSettings, make_rig
    from pourcli.workflow import PourRequest, build_task

    task = build_task(PourRequest(120.0, "red-cup", initial=300.0))
    trial = pour_and_write(make_rig(RigSettings(), task, 0), make_baseline("switch-fast"), task, tmp_path,
                           loop=LoopConfig(), kind="practice", seed=0)
    seq = trial_sequence(trial)
    np.testing.assert_array_equal(seq.y[:6], trial.omega_cmd_deg_s[:6])
    assert np.all(seq.y[:6] == 20.0)  # switch-fast tilts at +20 deg/s from the first tick
    motion = np.diff(trial.angle_deg[:7]) * 60
    assert motion[0] < 0.5 * 20.0 and motion.mean() < 0.9 * 20.0


def test_the_stall_guards_hover_window_is_not_taught() -> None:
    trial = pour_trial(np.random.default_rng(0), kind="practice")
    full = trial_sequence(trial)
    trial.stall_tripped_s = 200 / 60  # tripped at tick 200 after 90 ticks (1.5 s) without progress
    cut = trial_sequence(trial)
    assert len(cut) == len(full) - 90
    np.testing.assert_array_equal(cut.x[:110], full.x[:110])
    np.testing.assert_array_equal(cut.x[110:], full.x[200:])
    np.testing.assert_array_equal(cut.y[110:], full.y[200:])
    trial.stall_tripped_s = float("nan")  # the guard did not trip
    assert len(trial_sequence(trial)) == len(full)


def test_a_pour_that_never_started_loses_the_longer_window_it_stood_still() -> None:
    trial = pour_trial(np.random.default_rng(0), kind="practice")
    full = trial_sequence(trial)
    trial.weight_g[:] = 0.0  # nothing poured: the guard waited 4.5 s (270 ticks), not 1.5 s (90)
    trial.stall_tripped_s = 200 / 60
    assert len(full) > 200 and len(trial_sequence(trial)) == len(full) - 199  # all of [1, 200) is cut


def test_the_ticks_a_guard_commanded_weigh_less_in_the_loss() -> None:
    trial = pour_trial(np.random.default_rng(0), kind="practice")
    assert trial_sequence(trial).weight is None  # the policy's own pour: a plain mean
    trial.guard_tripped_s = 150 / 60  # the overshoot guard took over at tick 150
    seq = trial_sequence(trial)
    assert np.all(seq.weight[:150] == 1.0) and np.all(seq.weight[150:] == GUARD_TICK_WEIGHT)
    batch = pad([seq], Normalization(mean=(0.0,) * N_FEATURES, std=(1.0,) * N_FEATURES))
    w = batch.weights[: len(seq), 0].numpy()
    assert w.sum() == pytest.approx(1.0) and w[0] == pytest.approx(w[200] / GUARD_TICK_WEIGHT)
    wrong_after = batch.y.clone()
    wrong_after[150:] += 1.0  # an error of 1 only where the guard commanded
    assert float(batch.loss(wrong_after)) == pytest.approx(w[150:].sum())
    assert w[150:].sum() < 0.05  # 38 % of the ticks, 3 % of the loss
    trial.guard_tripped_s = float("nan")  # the stall guard instead: its hover window is cut as well
    trial.stall_tripped_s = 200 / 60
    seq = trial_sequence(trial)
    assert len(seq.weight) == len(seq.y) == len(trial_sequence(replace(trial, stall_tripped_s=float("nan")))) - 90
    assert np.all(seq.weight[:110] == 1.0) and np.all(seq.weight[110:] == GUARD_TICK_WEIGHT)


def test_a_practice_that_timed_out_teaches_nothing() -> None:
    """Standing still until the timeout (never started, or hovering) is no outcome to learn from."""
    trial = pour_trial(np.random.default_rng(0), kind="practice")
    trial.status, trial.status_reason = "aborted", "timeout: the pour had not ended after 30 s: turned back upright"
    assert unusable_reason(trial) == "status aborted"


def test_unusable_trials_are_named() -> None:
    trial = pour_trial(np.random.default_rng(0))
    assert unusable_reason(trial) is None
    trial.status = "fault"
    assert unusable_reason(trial) == "status fault"


def test_split_is_the_papers_and_seeded() -> None:
    train, val = split(284, seed=3)
    assert (len(train), len(val)) == (221, 63)
    assert not set(train) & set(val)
    assert np.array_equal(split(284, 3)[1], val) and not np.array_equal(split(284, 4)[1], val)
    with pytest.raises(ValueError):
        split(1, 0)


def test_validation_in_the_training_pass_is_that_of_the_kept_weights() -> None:
    rng = np.random.default_rng(2)
    seqs = [trial_sequence(pour_trial(rng)) for _ in range(6)]
    norm = fit_normalization(seqs)
    reports = []
    result = fit(seqs[:4], seqs[4:], norm, TrainConfig(epochs=8, lr=2e-2), on_epoch=reports.append)
    assert [r.epoch for r in reports] == list(range(1, 9)) and result.epochs_run == 8
    net = PouringNet().eval()
    net.load_state_dict(result.state_dict)
    with torch.no_grad():
        alone = float(pad(seqs[4:], norm).loss(net(pad(seqs[4:], norm).x)))
    assert alone == pytest.approx(result.best_val_loss, rel=1e-5)
    assert result.best_val_loss == min(r.val_loss for r in reports) < reports[0].val_loss
    assert reports[result.best_epoch - 1].val_loss == result.best_val_loss


def test_a_fine_tune_keeps_the_mean_of_its_last_epochs_weights() -> None:
    rng = np.random.default_rng(4)
    seqs = [trial_sequence(pour_trial(rng)) for _ in range(6)]
    norm = fit_normalization(seqs)
    parent = PouringNet().state_dict()

    def tune(epochs: int, average_last: int):
        config = TrainConfig(epochs=epochs, lr=2e-2, average_last=average_last)
        return fit(seqs[:4], seqs[4:], norm, config, init_state=parent)

    last, before_last, mean = tune(6, 1), tune(5, 1), tune(6, 2)
    for k, v in mean.state_dict.items():
        torch.testing.assert_close(v, (last.state_dict[k] + before_last.state_dict[k]) / 2)
    assert not torch.equal(last.state_dict["cell.weight_ih"], before_last.state_dict["cell.weight_ih"])
    assert (mean.averaged_epochs, mean.best_epoch, mean.epochs_run) == (2, 6, 6)
    net = PouringNet().eval()  # the validation loss reported is that of the mean weights
    net.load_state_dict(mean.state_dict)
    with torch.no_grad():
        alone = float(pad(seqs[4:], norm).loss(net(pad(seqs[4:], norm).x)))
    assert alone == pytest.approx(mean.best_val_loss, rel=1e-5)
    # the defaults: a fine-tune averages its last half of epochs; from scratch, the best epoch is kept
    assert TrainConfig(epochs=60).resolved(fine_tune=True).average_last == 30
    assert TrainConfig(epochs=60).resolved(fine_tune=False).average_last == 0
    assert tune(6, 0).averaged_epochs == 0
    reports = []  # each epoch's report says how many epochs the kept mean holds
    fit(seqs[:4], seqs[4:], norm, TrainConfig(epochs=6, lr=2e-2, average_last=3), init_state=parent,
        on_epoch=reports.append)
    assert [r.averaged for r in reports] == [0, 0, 0, 1, 2, 3]

    def stop_at_5(report) -> None:
        if report.epoch == 5:
            raise KeyboardInterrupt

    # stopped inside the window: the mean of the window's epochs validated and reported so far (3, 4)
    config = TrainConfig(epochs=6, lr=2e-2, average_last=4)
    stopped = fit(seqs[:4], seqs[4:], norm, config, init_state=parent, on_epoch=stop_at_5)
    assert stopped.interrupted and (stopped.averaged_epochs, stopped.best_epoch, stopped.epochs_run) == (2, 4, 4)
    third, fourth = tune(3, 1), tune(4, 1)
    for k, v in stopped.state_dict.items():
        torch.testing.assert_close(v, (third.state_dict[k] + fourth.state_dict[k]) / 2)


def test_training_holds_openblas_to_one_thread_and_lets_go_after() -> None:
    from threadpoolctl import threadpool_info

    def blas_threads() -> set[int]:
        return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}

    rng = np.random.default_rng(3)
    seqs = [trial_sequence(pour_trial(rng)) for _ in range(4)]
    seen, before = [], blas_threads()
    fit(seqs[:3], seqs[3:], fit_normalization(seqs), TrainConfig(epochs=2),
        on_epoch=lambda _: seen.append(blas_threads()))
    assert seen and all(threads == {1} for threads in seen)
    assert blas_threads() == before  # as it was


def test_padding_and_the_per_trial_loss() -> None:
    rng = np.random.default_rng(1)
    seqs = [trial_sequence(pour_trial(rng)) for _ in range(3)]
    norm = fit_normalization(seqs)
    batch = pad(seqs, norm, torch.float64)
    assert batch.x.shape == (max(map(len, seqs)), 3, 6)
    # normalized inputs: mean 0 / std 1 over the valid ticks (a constant feature keeps std 1)
    assert norm.std[2] == 1.0 and norm.std[4] == 1.0
    y_hat = torch.zeros_like(batch.y)
    want = np.mean([np.mean(((s.y - norm.y_mean) / norm.y_std) ** 2) for s in seqs])
    assert float(batch.loss(y_hat)) == pytest.approx(want)
    assert static_ranges(seqs)["f_2pour_g"][0] == min(s.x[0, 3] for s in seqs)
    # longest first, so the network can skip the padding; the loss is the same either way
    assert list(batch.lengths) == sorted(map(len, seqs), reverse=True) and len(set(batch.lengths)) > 1
    assert batch.weights[batch.lengths[-1] :, -1].abs().sum() == 0
    net = PouringNet().double().eval()
    with torch.no_grad():
        assert float(batch.loss(net(batch.x, batch.lengths))) == pytest.approx(float(batch.loss(net(batch.x))))


def test_train_write_load_and_fine_tune(home: Path) -> None:
    folder = demo_session(home, n=10)
    losses = []
    trained = train_model(
        [folder],
        model_id="T1",
        config=TrainConfig(epochs=40, seed=1),
        on_epoch=lambda r: losses.append((r.train_loss, r.val_loss)),
    )
    card = trained.card
    assert card.best_val_loss < losses[0][1]  # it learned something
    assert np.mean([t for t, _ in losses[-10:]]) < losses[0][0]
    assert (card.metrics["n_train"], card.metrics["n_val"]) == (8, 2)
    raw = json.loads((home / "models" / "T1" / "card.json").read_text())
    assert raw["features"][3] == "f_2pour_g" and raw["hidden_size"] == 16 and raw["parent"] is None
    assert raw["training_data"][0]["session"] == "demos" and len(raw["training_data"][0]["trials"]) == 10
    assert len(raw["training_data"][0]["sha256"]) == 64
    assert raw["ranges"]["H_mm"] == [120.0, 120.0]

    model = load_model("T1")
    assert model.source == "workspace"
    policy = model.policy()
    assert policy.model_id == "T1"

    # fine-tuning on trials from a taller container keeps the normalization and records the parent;
    # the container stays held to the parent's ranges (as the policy held it), the amounts merge
    rng = np.random.default_rng(9)
    practice = [pour_trial(rng, H=200.0, D=70.0, kind="practice") for _ in range(5)]
    tuned = fine_tune("T1", practice, model_id="T2", config=TrainConfig(epochs=5))
    assert tuned.card.parent == "T1" and tuned.card.normalization == card.normalization
    assert tuned.card.ranges["H_mm"] == [120.0, 120.0]
    poured = [t.poured_g for t in practice]
    assert tuned.card.ranges["f_2pour_g"][1] == max(card.ranges["f_2pour_g"][1], *poured)
    assert [e.id for e in list_models()] == ["T1", "T2"]
    with pytest.raises(ModelError, match="already exists"):
        save_model(tuned.card, load_model("T2").state_dict)
    # a fine-tune's own defaults: the larger step, and it stops once the validation loss stalls
    assert tuned.card.metrics["lr"] == FINE_TUNE_LR and tuned.card.metrics["patience"] == FINE_TUNE_PATIENCE
    assert card.metrics["lr"] == SCRATCH_LR and card.metrics["patience"] == 0
    stalled = fine_tune("T1", practice, model_id="T3", config=TrainConfig(epochs=400, patience=3))
    assert stalled.card.epochs_run == stalled.card.best_epoch + 3 < 400


def test_a_numbered_model_whose_id_another_process_took_meanwhile_takes_the_next(home: Path) -> None:
    """Two trainings in one workspace number their models as they start; the later one to save moves on,
    and one whose id was asked for (`--out`) is refused in one line. No trained model is lost silently."""
    train_model([demo_session(home, n=6)], model_id="T1", config=TrainConfig(epochs=2))
    rng = np.random.default_rng(3)
    practice = [pour_trial(rng, kind="practice") for _ in range(4)]

    def another_process_saves(planned: str) -> Callable[[object], None]:
        def on_epoch(_report: object) -> None:
            if not (home / "models" / planned).exists():
                save_model(replace(load_model("T1").card, id=planned), load_model("T1").state_dict)
        return on_epoch

    numbered = fine_tune("T1", practice, model_id="M1", config=TrainConfig(epochs=2), renumber=True,
                         on_epoch=another_process_saves("M1"))
    assert numbered.model_id == numbered.card.id == "M2" and load_model("M2").card.parent == "T1"
    assert load_model("M1").card.parent is None  # the other process's model is untouched
    # taken already when the epochs start (saved between GSSP planning the id and fine-tuning): the next too
    early = fine_tune("T1", practice, model_id="M1", config=TrainConfig(epochs=2), renumber=True)
    assert early.model_id == early.card.id == "M3" and load_model("M3").card.parent == "T1"
    demos = home / "sessions" / "demos"
    auto = train_model([demos], config=TrainConfig(epochs=2), on_epoch=another_process_saves("M4"))
    assert auto.model_id == "M5"
    with pytest.raises(ModelIdTaken, match="created meanwhile by another process|already exists"):
        fine_tune("T1", practice, model_id="M6", config=TrainConfig(epochs=2), on_epoch=another_process_saves("M6"))
    with pytest.raises(ModelIdTaken, match="already exists"):  # asked for by name, the id is not moved
        fine_tune("T1", practice, model_id="M6", config=TrainConfig(epochs=2))


def test_a_card_that_does_not_match_its_weights_is_a_clear_error(home: Path) -> None:
    net_state = PouringNet().state_dict()  # the ARCHITECTURE.md names and shapes (test_lstm checks them)
    norm = fit_normalization([trial_sequence(pour_trial(np.random.default_rng(0)))])
    save_model(card_mod.ModelCard(id="ok", normalization=norm), net_state)
    folder = home / "models" / "ok"
    raw = json.loads((folder / "card.json").read_text())
    raw["hidden_size"] = 32
    (folder / "card.json").write_text(json.dumps(raw))
    with pytest.raises(ModelError, match="hidden size 32") as e:
        load_model("ok")
    assert "\n" not in str(e.value)
    with pytest.raises(ModelError, match="no model 'nope'"):
        load_model("nope")


@pytest.mark.parametrize(("edit", "words"), [
    (lambda raw: raw["normalization"].update(std=[0.0] * 6), "positive std"),
    (lambda raw: raw["normalization"].update(y_std=float("nan")), "positive std"),
    (lambda raw: raw["ranges"].update(H_mm=[180.0, 90.0]), "ranges.H_mm must be"),
    (lambda raw: raw["ranges"].update(H_mm=[90.0]), "ranges.H_mm must be"),
    (lambda raw: raw.update(id="../elsewhere"), "the card names model '../elsewhere'"),
    (lambda raw: raw.update(ranges=None), "ranges holds null, not an object"),
    (lambda raw: raw.update(hidden_size="16"), 'hidden_size holds "16", not a whole number'),
    (lambda raw: raw.update(epochs=True), "epochs holds true"),
    (lambda raw: raw.update(training_data=[1]), "training_data holds an entry that is not an object"),
    (lambda raw: raw.update(recipe=[["pour", "train"]]), "recipe holds a line that is not text"),
    (lambda raw: raw.update(gssp={"before": 5}), "gssp.before is not an object"),
    (lambda raw: raw.update(parent=7), "parent holds 7, not text or null"),
])
def test_a_card_that_cannot_pour_is_refused_at_load(home: Path, edit, words: str) -> None:
    """A hand-edited card is refused in one line before any pour, not with numpy warnings at the first tick."""
    norm = fit_normalization([trial_sequence(pour_trial(np.random.default_rng(0)))])
    save_model(card_mod.ModelCard(id="ok", normalization=norm, ranges={"H_mm": [90.0, 180.0]}),
               PouringNet().state_dict())
    load_model("ok")
    path = home / "models" / "ok" / "card.json"
    raw = json.loads(path.read_text())
    edit(raw)
    path.write_text(json.dumps(raw))
    with pytest.raises(ModelError, match=words) as e:
        load_model("ok")
    assert "\n" not in str(e.value)


def test_models_whose_cards_name_each_other_as_parents_are_still_listed(home: Path) -> None:
    norm = fit_normalization([trial_sequence(pour_trial(np.random.default_rng(0)))])
    for model_id, parent in (("A", "B"), ("B", "A"), ("C", None)):
        save_model(card_mod.ModelCard(id=model_id, normalization=norm, parent=parent), PouringNet().state_dict())
    assert sorted(e.id for _, e in lineage()) == ["A", "B", "C"]


def test_workspace_model_shadows_the_shipped_one(home: Path) -> None:
    demo_session(home, n=4)
    shipped = train_model([home / "sessions" / "demos"], model_id=DEFAULT_MODEL_ID, config=TrainConfig(epochs=2))
    (home / "shipped").mkdir()
    shipped.path.rename(home / "shipped" / DEFAULT_MODEL_ID)
    assert load_model().source == "shipped"
    train_model([home / "sessions" / "demos"], model_id=DEFAULT_MODEL_ID, config=TrainConfig(epochs=2, seed=5))
    assert load_model().source == "workspace"
    assert [(e.id, e.source) for e in list_models()] == [(DEFAULT_MODEL_ID, "workspace")]


def _app():
    import typer

    from pourcli.cli.train import register

    app = typer.Typer()
    register(app)
    app.command("noop", hidden=True)(lambda: None)  # keeps typer in multi-command mode
    return app


def test_pour_train_cli(home: Path) -> None:
    demo_session(home, n=6)
    runner = CliRunner()
    result = runner.invoke(_app(), ["train", "demos", "--epochs", "3", "--out", "C1", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["model"] == "C1" and doc["epochs_run"] == 3 and doc["n_train"] + doc["n_val"] == 6
    assert (home / "models" / "C1" / "weights.pt").is_file()
    tuned = runner.invoke(_app(), ["train", "demos", "--from", "C1", "--epochs", "2", "--json"])
    assert tuned.exit_code == 0, tuned.output
    assert json.loads(tuned.stdout)["parent"] == "C1" and json.loads(tuned.stdout)["model"] == "M1"
    # without --epochs a fine-tune runs batch GSSP's count of epochs, not the 2000 of training from scratch
    default = runner.invoke(_app(), ["train", "demos", "--from", "C1", "--json"])
    assert default.exit_code == 0, default.output
    assert json.loads(default.stdout)["epochs"] == FINE_TUNE_EPOCHS == DEFAULT_EPOCHS["batch"]
    card = load_model(json.loads(default.stdout)["model"]).card
    assert card.metrics["lr"] == FINE_TUNE_LR == DEFAULT_LR["batch"]  # `pour train --from` fine-tunes as batch GSSP
    # ...and keeps the mean of its last half of epochs, which the text says
    assert json.loads(default.stdout)["averaged_epochs"] == card.metrics["averaged_epochs"] == FINE_TUNE_EPOCHS // 2
    assert json.loads(result.stdout)["averaged_epochs"] == 0
    text = runner.invoke(_app(), ["train", "demos", "--from", "C1", "--epochs", "4"])
    assert text.exit_code == 0 and "the mean of epochs 3-4/4, validation loss" in text.output


def test_pour_train_names_the_evaluation_that_says_how_the_model_pours(home: Path) -> None:
    # The validation loss does not rank models by how they pour: the text ends with the command that
    # pours the new model with what its trials were poured with, on the simulated rig.
    demo_session(home, n=4)
    demo_session(home, n=2, seed=1, name="grains", container="jar", material="rice")
    demo_session(home, n=3, seed=2, name="by-hand", rig="hardware")
    runner = CliRunner()
    text = runner.invoke(_app(), ["train", "demos", "grains", "--epochs", "2", "--out", "C1"])
    assert text.exit_code == 0, text.output
    # each material with its own containers (eval pours every container with every material)
    assert "how it pours (the validation loss does not say): pour eval --model C1 --containers cup; " \
           "pour eval --model C1 --containers jar --materials rice" in text.stderr
    for path in (home / "sessions" / "grains").glob("*.h5"):  # recorded on a slower simulated scale
        trial = sessions.read_trial(path)
        trial.extra["scale"] = "load-cell"
        path.unlink()
        sessions.write_trial(path.parent, trial)
    on_its_scale = runner.invoke(_app(), ["train", "grains", "--epochs", "2", "--out", "C3"])
    assert on_its_scale.stderr.strip().endswith("--containers jar --materials rice --scale load-cell")
    for path in (home / "sessions" / "grains").glob("*.h5"):  # the default class is named too: without
        trial = sessions.read_trial(path)  # it, eval would pour on rig.toml's [sim] scale
        trial.extra["scale"] = "ft-sensor"
        path.unlink()
        sessions.write_trial(path.parent, trial)
    on_default = runner.invoke(_app(), ["train", "grains", "--epochs", "2", "--out", "C4"])
    assert on_default.stderr.strip().endswith("--scale ft-sensor")
    water_only = runner.invoke(_app(), ["train", "demos", "--epochs", "2", "--out", "C2"])
    assert water_only.stderr.strip().endswith("pour eval --model C2 --containers cup")
    assert "how it pours" not in runner.invoke(_app(), ["train", "demos", "--epochs", "2", "--json"]).stderr
    # poured on a real rig: the simulator would say little
    assert "how it pours" not in runner.invoke(_app(), ["train", "by-hand", "--epochs", "2"]).stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "missing"], "no session 'missing'"),
        (["train", "demos", "--out", "C1"], "already exists"),
        (["train", "demos", "--from", "nope"], "no model 'nope'"),
        (["train", "demos", "--kind", "eval"], "no eval trials"),
        (["train", "demos", "--kind", "bogus"], "unknown trial kind"),
        (["train", "demos", "--out", "bad id"], "invalid model id"),
        (["train", "demos", "--seed", "-3"], "--seed must be between 0 and"),
        (["train", "demos", "--seed", str(2**70)], "--seed must be between 0 and"),
        (["train", "demos", "--out", "auto"], "model id 'auto' is reserved"),  # (`--model auto` picks one)
        (["train", "demos", "--out", "t" * 300], "at most 100"),  # (its folder's name would not fit)
    ],
)
def test_pour_train_bad_input_is_one_line_and_exit_2(home: Path, pour_cli, args: list[str], message: str) -> None:
    demo_session(home, n=3)
    (home / "models" / "C1").mkdir(parents=True)
    code, out, err = pour_cli(*args, "--epochs", "1")
    assert code == 2, err
    assert message in err and len(err.splitlines()) == 1  # (no blank line before it either)


def test_an_epoch_count_past_the_cap_is_refused_before_training(home: Path, pour_cli) -> None:
    demo_session(home, n=3)
    code, _, err = pour_cli("train", "demos", "--epochs", "99999999")
    assert code == 2 and "--epochs" in err and "100000" in err and len(err.strip().splitlines()) == 1
    assert not (home / "models").exists() or not any((home / "models").iterdir())


def test_a_stray_file_among_the_models_is_stepped_over_by_the_numbered_id(home: Path, pour_cli) -> None:
    demo_session(home, n=3)
    (home / "models").mkdir()
    (home / "models" / "M1").write_text("notes")
    code, out, err = pour_cli("train", "demos", "--epochs", "1", "--json")
    assert code == 0 and json.loads(out)["model"] == "M2", err


def test_models_that_is_a_file_is_found_before_any_work(home: Path, pour_cli) -> None:
    demo_session(home, n=3)
    (home / "models").write_text("")
    for args in (("train", "demos", "--epochs", "1"), ("gssp", "--mode", "batch", "--n", "3")):
        code, _, err = pour_cli(*args)
        assert code == 2 and "models is a file, not a folder" in err and len(err.strip().splitlines()) == 1, args
    assert [p.name for p in (home / "sessions").iterdir()] == ["demos"]  # nothing practised


def test_a_model_trained_under_a_shipped_id_says_it_stands_in_for_it(home: Path, pour_cli) -> None:
    demo_session(home, n=3)
    (home / "shipped" / "M0").mkdir(parents=True)  # (the fixture's stand-in for the package's models)
    code, _, err = pour_cli("train", "demos", "--epochs", "1", "--out", "M0")
    assert code == 0, err
    assert "this workspace's M0 now stands in for the shipped M0" in err
    code, _, err = pour_cli("run", "--target", "50", "--seed", "1")
    assert "M0: the base model" in err and "this workspace's M0, standing in for the shipped one" in err
    code, _, err = pour_cli("train", "demos", "--epochs", "1", "--out", "C2")
    assert code == 0 and "stands in" not in err


def test_ctrl_c_keeps_the_best_model_so_far(home: Path) -> None:
    folder = demo_session(home, n=4)

    def interrupt_at_3(report) -> None:
        if report.epoch == 3:
            raise KeyboardInterrupt

    trained = train_model([folder], model_id="I1", config=TrainConfig(epochs=50), on_epoch=interrupt_at_3)
    assert trained.card.metrics["interrupted"] is True
    assert trained.card.epochs_run == 2 and 1 <= trained.card.best_epoch <= 3
    assert load_model("I1").card.epochs == 50


def test_training_skips_an_unreadable_trial_or_refuses_with_strict(home: Path, pour_cli) -> None:
    folder = demo_session(home, n=5)
    bad = sorted(folder.glob("*.h5"))[2]
    bad.write_bytes(b"damaged")
    trained = train_model([folder], model_id="U1", config=TrainConfig(epochs=2))
    assert trained.card.metrics["n_train"] + trained.card.metrics["n_val"] == 4
    assert any(note.startswith(f"{bad.name}: unreadable") for note in trained.skipped)
    assert bad.name not in json.dumps(trained.card.training_data)
    code, out, err = pour_cli("train", "demos", "--epochs", "1", "--out", "U2", "--json")
    assert code == 0, err
    assert json.loads(out)["n_skipped"] == 1 and f"skipped {bad.name}: unreadable" in err
    code, _, err = pour_cli("train", "demos", "--epochs", "1", "--out", "U3", "--strict")
    assert code == 2 and "--strict" in err and bad.name in err and len(err.strip().splitlines()) == 1
    assert not (home / "models" / "U3").exists()


# -- rehearsal: the base model's demos mixed into a fine-tune ------------------------------


def card_for(tmp: Path, n: int = 6) -> ModelCard:
    folder = tmp / "sessions" / "demos"
    rng = np.random.default_rng(0)
    trials = [sessions.read_trial(sessions.write_trial(folder, pour_trial(rng))) for _ in range(n)]
    sessions.write_trial(folder, pour_trial(rng, kind="practice"))  # not a demo: never rehearsed
    return ModelCard.from_json({**_MINIMAL, "training_data": provenance(trials)})


_MINIMAL = {
    "schema": "pourcli.model/1", "id": "M0", "hidden_size": 16, "dropout": 0.5,
    "normalization": {"mean": [0] * 6, "std": [1] * 6, "y_mean": 0, "y_std": 1}, "ranges": {},
}


def test_the_demos_the_card_lists_are_found_in_the_workspace(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("POUR_HOME", str(tmp_path))
    card = card_for(tmp_path)
    assert [p.name for p in demo_files(card)] == [f"{k:04d}-demo.h5" for k in range(1, 7)]
    picked = rehearsal_demos(card, 3, seed=1)
    assert len(picked) == 3 and all(t.kind == "demo" for t in picked)
    assert [t.path for t in picked] == [t.path for t in rehearsal_demos(card, 3, seed=1)]
    assert len({tuple(t.path.name for t in rehearsal_demos(card, 3, seed=s)) for s in range(6)}) > 1
    assert len(rehearsal_demos(card, 50, seed=1)) == 6  # all there are
    assert len(rehearsal_demos(card, 6, seed=1, exclude=demo_files(card)[:4])) == 2


def test_without_the_demos_there_is_nothing_to_rehearse(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("POUR_HOME", str(tmp_path))
    card = card_for(tmp_path)
    (tmp_path / "sessions" / "demos").rename(tmp_path / "moved")
    assert demo_files(card) == [] and rehearsal_demos(card, 3, seed=0) == []


def test_a_session_without_two_usable_trials_is_refused_before_any_work(home: Path, pour_cli) -> None:
    """A session of aborted pours raised IndexError from the ranges, before the count was checked."""
    folder = demo_session(home, n=3)
    for path in sessions.list_trials(folder):
        trial = sessions.read_trial(path)
        trial.status, trial.status_reason = "aborted", "hung up (SIGHUP: the terminal closed)"
        path.unlink()
        sessions.write_trial(folder, trial)
    code, _, err = pour_cli("train", "demos", "--epochs", "2")
    assert code == 2 and "needs at least 2 usable trials" in err and "left out" in err, err
    assert len(err.strip().splitlines()) <= 4  # (the skipped notes are not printed: the error is one line)
