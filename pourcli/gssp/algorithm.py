"""GSSP, the paper's Algorithm 1: practice with a model, fine-tune it on the practices, evaluate.

- batch: practice n (paper: 36-54) with the base model, fine-tune it once on those practices.
- gradual: practice n (5-15) with the current model; stop once their mean error is under the
  threshold, else fine-tune the current model on all practices so far, draw new requirements
  and practice again. After `max_iterations` fine-tunes a last round practises with the last
  model made; if that one is above the threshold too, the run ends with the model whose round
  erred least (`RunState.new_model`).

Both evaluate the base and the final model on the same fixed amounts and rig seeds (those of
`pour eval --seed <eval_seed>`). Every pour is saved in the run state (`pourcli.gssp.state`) as it
finishes, so `run` carries a run on from wherever it stopped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, replace
from pathlib import Path

from pourcli import file_lock, sessions
from pourcli.containers import Container, Material, load_library
from pourcli.control import LoopConfig
from pourcli.evaluate import draw_amounts, eval_seeds
from pourcli.gssp.practice import GsspError, practice_amounts, practice_seed
from pourcli.gssp.state import STATE_FILE, Evaluation, GsspConfig, Iteration, RunState, finite_json
from pourcli.policy.base import Policy
from pourcli.pouring import Amounts, PourResult, PourStopped, Watch, error_stats, hang_counts, pour_amounts
from pourcli.practice_plan import next_active, practised, requirement_range
from pourcli.rig.factory import RigSettings


class Listener:
    """What a GSSP run reports as it goes; the CLI draws progress from it. The default is silent."""

    watch: Watch | None = None  # live hooks for each pour (the dashboard's), none by default
    rig: RigSettings = RigSettings()  # a watched run paces the simulated rig in real time

    def stage(self, text: str, total: int, finished: Sequence[PourResult] = (), kind: str = "practice") -> None:
        """A stage of `total` pours (kind practice or eval) starts or resumes after the `finished` ones."""

    def pour_done(self, record: PourResult, done: int, total: int) -> None:
        """A pour of the current stage finished."""

    def iteration_done(self, iteration: Iteration, threshold: float | None, unit: str, last: bool = False) -> None:
        """An iteration's practices are all in (mean_error is set); `last`: no fine-tune follows it."""

    def fine_tune(self, parent: str, model_id: str, n_trials: int, epochs: int) -> Callable | None:
        """Fine-tuning starts; returns an `on_epoch` callback (or None)."""
        return None


LOCK_FILE = ".gssp.lock"  # held by the process that runs (or starts) a session's GSSP run


@contextmanager
def _the_only_run(session: Path) -> Iterator[None]:
    """One process at a time runs a session's GSSP: two would each keep their own state and write
    over the other's (the trials and the model of one orphaned)."""
    with ExitStack() as held:
        try:
            held.enter_context(file_lock.exclusive(session / LOCK_FILE, wait=False))
        except file_lock.Locked:
            raise GsspError(f"session {session.name} is in use by another pour gssp: wait for it to end, or "
                            "choose another --session") from None
        except OSError:
            pass  # a session nobody can write (archived, read-only) nobody can run: a finished run's report reads
        yield


def start(config: GsspConfig, session: Path) -> RunState:
    """A new run in `session`, or the stored one when the session holds the same run (resume).

    A session holding a different run is an error: resume it with `--resume`, or use another; one
    that another process is running is an error too.
    """
    config = config.check()
    with _the_only_run(session):
        return _start(config, session)


def _start(config: GsspConfig, session: Path) -> RunState:
    stored = RunState.load(session)
    if stored is None:
        state = RunState(config)
        state.save(session)
        return state
    if _comparable(stored.config) != _comparable(config):
        c = stored.config
        raise GsspError(f"session {session.name} holds another GSSP run ({c.mode}, {c.container} · {c.material}, "
                        f"base {c.base_model}); resume it with --resume {session.name} or choose another --session")
    return stored


def _comparable(config: GsspConfig) -> dict:
    return asdict(replace(config, with_demos=tuple(sorted(config.with_demos))))


def resume(session: Path) -> RunState:
    """The run stored in `session`; refused at once when another process runs it."""
    with _the_only_run(session):
        state = RunState.load(session)
    if state is None:
        raise GsspError(f"session {session.name} holds no GSSP run ({STATE_FILE} not found)")
    return state


def run(state: RunState, session: Path, listener: Listener | None = None) -> RunState:
    """Carry the run to its end from wherever it stopped. Returns the finished state.

    Another process running the session's GSSP meanwhile is an error (see `_the_only_run`)."""
    with _the_only_run(session):
        return _run(state, session, listener)


def _run(state: RunState, session: Path, listener: Listener | None) -> RunState:
    from pourcli.learn import registry

    if state.done:  # (a run finished by an earlier version may have fewer rounds than this one makes)
        return state
    listen = listener or Listener()
    cfg = state.config
    lib = load_library()
    container, material = lib.container(cfg.container), lib.material(cfg.material)
    unit = material.unit
    registry.load_model(cfg.base_model)  # a missing or broken base model fails before anything moves
    eval_amounts = draw_amounts(container, material, cfg.eval_pours, cfg.eval_seed)
    seeds = eval_seeds(cfg.eval_seed, cfg.eval_pours)

    def save(_: PourResult | None = None) -> None:
        state.save(session)

    if state.before is None:
        state.before = Evaluation(cfg.base_model)
    _evaluate(state.before, eval_amounts, seeds, container, material, session, cfg, listen, save,
              f"before: evaluating {cfg.base_model}")

    for index in range(1, cfg.practice_rounds + 1):
        if index > len(state.iterations):
            # the active plan picks each requirement once the practices before it are in
            requirements = practice_amounts(container, material, cfg.n, cfg.seed, index) if cfg.plan == "random" else []
            state.iterations.append(Iteration(index, state.current_model, requirements))
            save()
        it = state.iterations[index - 1]
        _practice(state, it, container, material, session, cfg, listen, save)
        if cfg.mode == "gradual" and it.mean_error is not None and it.mean_error < cfg.threshold:
            state.converged = True
            save()
            break
        if index > cfg.fine_tunes_allowed:  # the last round only measured the last model made
            break
        _fine_tune(state, it, session, cfg, unit, listen, save)

    final = state.new_model
    if final == cfg.base_model:
        state.after = Evaluation(final, list(state.before.pours))
    else:
        if state.after is None or state.after.model != final:
            state.after = Evaluation(final)
        _evaluate(state.after, eval_amounts, seeds, container, material, session, cfg, listen, save,
                  f"after: evaluating {final}")
        _record_evaluation(final, state, unit)
    state.done = True
    save()
    return state


def _evaluate(
    ev: Evaluation,
    amounts: list[Amounts],
    seeds: list[int],
    container: Container,
    material: Material,
    session: Path,
    cfg: GsspConfig,
    listen: Listener,
    save: Callable[[PourResult | None], None],
    label: str,
) -> None:
    done = len(ev.pours)
    if done >= len(amounts):
        return
    listen.stage(label, len(amounts), ev.pours, kind="eval")
    policy = _policy(ev.model)

    def keep(record: PourResult) -> None:
        ev.pours.append(record)
        save(record)
        listen.pour_done(record, len(ev.pours), len(amounts))

    pour_amounts(policy, container, material, amounts[done:], seeds[done:], session=session, kind="eval",
                 rig=replace(listen.rig, scale=cfg.scale, twin=cfg.twin), loop=LoopConfig(guard=cfg.eval_guard),
                 on_pour=keep, watch=listen.watch)


def _practice(
    state: RunState,
    it: Iteration,
    container: Container,
    material: Material,
    session: Path,
    cfg: GsspConfig,
    listen: Listener,
    save: Callable[[PourResult | None], None],
) -> None:
    done = len(it.pours)
    total = cfg.n
    if done < total:
        listen.stage(f"iteration {it.index}: practising with {it.model}", total, it.pours, kind="practice")
        policy = _policy(it.model)

        def keep(record: PourResult) -> None:
            it.pours.append(record)
            save(record)
            listen.pour_done(record, len(it.pours), total)

        rig, loop = replace(listen.rig, scale=cfg.scale, twin=cfg.twin), LoopConfig(guard=cfg.guard)
        if len(it.requirements) >= total:  # all chosen already (random plan): one list, side by side on the sim
            pour_amounts(policy, container, material, it.requirements[done:total],
                         [practice_seed(cfg.seed, it.index, k) for k in range(done, total)], session=session,
                         kind="practice", rig=rig, loop=loop, on_pour=keep, watch=listen.watch,
                         meanwhile=_warm_up_training)
        for k in range(len(it.pours), total):
            if k == len(it.requirements):  # active plan: choose it now, from every practice so far
                it.requirements.append(_next_active(state, it, container, material, cfg))
                save(None)
            pour_amounts(policy, container, material, [it.requirements[k]], [practice_seed(cfg.seed, it.index, k)],
                         session=session, kind="practice", rig=rig, loop=loop, on_pour=keep, watch=listen.watch)
    if it.mean_error is None:
        it.mean_error = error_stats(it.pours).mu_e
        save(None)
        listen.iteration_done(it, cfg.threshold if cfg.mode == "gradual" else None, material.unit,
                              last=it.index > cfg.fine_tunes_allowed)


def _warm_up_training() -> None:
    """The fine-tune's start-up (torch, the compiled kernels) while the practices pour side by side."""
    from pourcli.learn.train import warm_up

    warm_up()


def _next_active(state: RunState, it: Iteration, container: Container, material: Material,
                 cfg: GsspConfig) -> Amounts:
    """The active plan's next requirement; earlier iterations' practices count as older."""
    history = [p for i in state.iterations[: it.index] for p in practised(i.pours, age=it.index - i.index)]
    index = sum(len(i.pours) for i in state.iterations[: it.index])  # of the practice in the whole run
    return next_active(requirement_range(container, material), history, seed=cfg.seed, index=index)


def _fine_tune(
    state: RunState,
    it: Iteration,
    session: Path,
    cfg: GsspConfig,
    unit: str,
    listen: Listener,
    save: Callable[[PourResult | None], None],
) -> None:
    """Fine-tune the iteration's model on every practice so far (plus the demos when asked)."""
    from pourcli.learn import registry
    from pourcli.learn.rehearsal import rehearsal_demos
    from pourcli.learn.train import TrainConfig, fine_tune

    if it.fine_tune_done:
        return
    if it.fine_tuned is not None and _made_by(it.fine_tuned, session, it.index):
        it.fine_tune_done = True  # trained and saved before the state could say so
        save(None)
        return
    if it.fine_tuned is None or registry.model_exists(it.fine_tuned):
        it.fine_tuned = registry.next_model_id()
        save(None)
    trials = [sessions.read_trial(p.trial) for i in state.iterations[: it.index] for p in i.pours]
    n_practices = len(trials)
    trials += [t for folder in cfg.with_demos for t in sessions.session_trials(Path(folder), kind="demo")]
    usable = [t for t in trials if t.status == "ok" and math.isfinite(t.poured_g)]
    if len(usable) < 2:
        raise GsspError(
            f"only {len(usable)} of {len(trials)} practices finished normally: {it.model} cannot pour with "
            f"{cfg.container} · {cfg.material} (look at the trials in {session}); nothing to fine-tune on"
        )
    rehearsed = []  # asked for: as many of the base model's demos as there are usable practices
    if cfg.rehearse and not cfg.with_demos:
        check_rehearsal(cfg)  # (a resumed run: the demos may have gone since it started)
        rehearsed = rehearsal_demos(registry.load_model(cfg.base_model).card, len(usable), cfg.seed)
        trials += rehearsed
    on_epoch = listen.fine_tune(it.model, it.fine_tuned, len(usable) + len(rehearsed), cfg.epochs)
    provenance = {
        "mode": cfg.mode,
        "container": cfg.container,
        "material": cfg.material,
        "base_model": cfg.base_model,
        "session": str(session),
        "iteration": it.index,
        "n_practices": n_practices,
        "with_demos": list(cfg.with_demos),
        "rehearsal_demos": len(rehearsed),
        "plan": cfg.plan,
        "practice_mean_error": it.mean_error,
        "unit": unit,
        "twin": cfg.twin or "",  # the twin's rig the practices were poured on ("" for the default simulator)
        "scale": cfg.scale,  # the simulated scale's class they were read by
    }
    config = TrainConfig(epochs=cfg.epochs, lr=cfg.lr, seed=cfg.seed)
    # (renumber: another run in the workspace may save a model under the planned id meanwhile)
    trained = fine_tune(it.model, trials, model_id=it.fine_tuned, config=config, on_epoch=on_epoch, gssp=provenance,
                        renumber=True)
    it.fine_tuned = trained.model_id
    if trained.card.metrics.get("interrupted"):
        # kept as the model so far, but not the iteration's: a resumed run trains that one again, whole
        save(None)
        raise PourStopped(f"fine-tuning {trained.model_id} interrupted at epoch {trained.card.epochs_run} of "
                          f"{cfg.epochs} (kept as it was; a resumed run fine-tunes again)")
    it.fine_tune_done = True
    save(None)


def check_rehearsal(cfg: GsspConfig) -> None:
    """GsspError when `--rehearse` is asked for but none of the base model's demos is in the workspace."""
    from pourcli.learn import registry
    from pourcli.learn.rehearsal import missing_demos

    if cfg.rehearse and not cfg.with_demos:
        reason = missing_demos(registry.load_model(cfg.base_model).card)
        if reason:
            raise GsspError(reason)


def _made_by(model_id: str, session: Path, iteration: int) -> bool:
    from pourcli.learn import registry

    if not registry.model_exists(model_id):
        return False
    card = registry.load_model(model_id).card
    return (card.gssp.get("session") == str(session) and card.gssp.get("iteration") == iteration
            and not card.metrics.get("interrupted"))


def _record_evaluation(model_id: str, state: RunState, unit: str) -> None:
    """Write the before/after figures into the new model's card (for `pour models` and the selector)."""
    from pourcli.learn import registry

    card = registry.load_model(model_id).card
    gssp = {**card.gssp, "before": _eval_json(state.before, unit), "after": _eval_json(state.after, unit)}
    registry.update_card(replace(card, gssp=gssp))


def _eval_json(ev: Evaluation | None, unit: str) -> dict | None:
    """An evaluation scored as `pour eval` scores it: against the truth where the rig knows it."""
    if ev is None:
        return None
    scale = error_stats(ev.pours)
    return {"model": ev.model, **error_stats(ev.pours, truth=True).to_json(unit),
            # (GSSP pours on a simulated rig, which knows the truth: trials from before it was kept read "scale")
            "scored_against": "truth" if not ev.pours or any(math.isfinite(p.true_poured) for p in ev.pours)
            else "scale",
            "mu_e_scale": scale.mu_e, "sigma_e_scale": scale.sigma_e, **hang_counts(ev.pours)}


def _policy(model_id: str) -> Policy:
    from pourcli.learn import registry

    return registry.load_model(model_id).policy()


def report(state: RunState, session: Path) -> dict:
    """The `pour gssp --json` document."""
    cfg = state.config
    unit = load_library().material(cfg.material).unit
    doc = {
        "session": session.name,
        "mode": cfg.mode,
        "container": cfg.container,
        "material": cfg.material,
        "unit": unit,
        "base_model": cfg.base_model,
        "new_model": state.new_model,
        "models_made": state.models_made,
        "n": cfg.n,
        "epochs": cfg.epochs,
        "lr": cfg.lr,
        "guard": cfg.guard,
        "eval_guard": cfg.eval_guard,
        "plan": cfg.plan,
        "rehearse": cfg.rehearse,
        "with_demos": list(cfg.with_demos),
        "eval_seed": cfg.eval_seed,
        "before": _eval_json(state.before, unit),
        "after": _eval_json(state.after, unit),
        "reduction": _reduction(state, unit),
        "done": state.done,
    }
    if cfg.mode == "gradual":
        doc["threshold"] = cfg.threshold
        doc["converged"] = state.converged
        doc["iterations"] = [
            {"index": it.index, "model": it.model, "n": len(it.pours), "mean_error": it.mean_error,
             "fine_tuned": it.fine_tuned if it.fine_tune_done else None, **hang_counts(it.pours)}
            for it in state.iterations
        ]
    return finite_json(doc)


def _reduction(state: RunState, unit: str) -> float | None:
    """Relative cut of mu_e from before to after (0.69 = the paper's wine bottle)."""
    before, after = _eval_json(state.before, unit), _eval_json(state.after, unit)
    if not before or not after or not before["mu_e"] or after["mu_e"] is None:
        return None
    return 1.0 - after["mu_e"] / before["mu_e"]


