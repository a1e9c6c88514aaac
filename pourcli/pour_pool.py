"""Simulated pours of a list, side by side in worker processes.

A simulated pour is computation only: its outcome depends on the policy, the task and the seed,
nothing else. When the policy keeps nothing from one pour to the next (`independent_pours`), the
pours of a list may run in any order, so `pour_amounts` hands them to worker processes, one per
core, and writes their trials in the list's order as they come back: the same trials and files
as one by one, in about 1/cores of the time. Real hardware, a watched pour (real time, the
dashboard) and a policy with memory across pours (the synthetic people) pour one by one.

The workers are forked (where the platform can), once per process at its first list, and kept for
its later ones. Forked, not spawned: a spawned worker imports the parent's main module again, which
runs `python -m pourcli` a second time and breaks a user's script without a main guard. A GSSP run
forks them at its first list, usually before any training; a resumed one may fork after a
fine-tune, whose threads (torch's one, the kernels' column groups, OpenBLAS held to one) have all
ended by then, and a worker never calls torch. The workers ignore Ctrl-C and
SIGTERM: the parent stops, cancels the pours not started and drops those in flight (none is
written: a resumed run pours them again, with the same seeds).
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import signal
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from pourcli.control import LoopConfig
from pourcli.cpu import cores
from pourcli.errors import OperationFailed
from pourcli.policy.base import Policy
from pourcli.pouring import pour_on
from pourcli.rig.factory import RigSettings, make_rig
from pourcli.sessions import Trial
from pourcli.task import PourTask

_pool: ProcessPoolExecutor | None = None
# Where a pour finds its workspace, rig configuration (the scale's calibration), twins and tilt tables.
_ENVIRONMENT = ("POUR_HOME", "POUR_RIG_CONFIG", "POUR_CACHE_DIR", "XDG_CONFIG_HOME", "HOME")


def can_pool(policy: Policy, rig: RigSettings, n: int, watched: bool) -> bool:
    """Whether `n` pours with `policy` on `rig` may run side by side (see the module docstring)."""
    return (n > 1 and cores() > 1 and "fork" in multiprocessing.get_all_start_methods() and rig.kind == "sim"
            and not rig.realtime and not watched and getattr(policy, "independent_pours", False))


def pooled_pours(policy: Policy, tasks: Sequence[PourTask], seeds: Sequence[int], *, rig: RigSettings,
                 loop: LoopConfig, kind: str, meanwhile: Callable[[], None] | None = None,
                 ) -> Generator[Trial, None, None]:
    """The trials of the pours of `tasks`, poured in the worker processes, yielded in order.

    `meanwhile` runs in this process once every pour is handed out (the workers are forked by then).
    """
    env = {name: os.environ.get(name) for name in _ENVIRONMENT}
    futures: list[Future[Trial]] = [_workers().submit(_pour_one, policy, task, seed, rig, loop, kind, env)
                                    for task, seed in zip(tasks, seeds, strict=True)]
    try:
        if meanwhile is not None:
            meanwhile()
        for future in futures:
            try:
                yield future.result()
            except BrokenProcessPool as e:
                stop_workers()
                raise OperationFailed(f"a worker process of the simulated pours died ({e})") from None
    finally:  # stopped (Ctrl-C, SIGTERM, a failed pour, the caller gave up): nothing more is started
        for future in futures:
            future.cancel()


def _workers() -> ProcessPoolExecutor:
    global _pool
    if _pool is None:
        _pool = ProcessPoolExecutor(cores(), mp_context=multiprocessing.get_context("fork"),
                                    initializer=_ignore_stop_signals)
        atexit.register(_pool.shutdown, wait=False, cancel_futures=True)
    return _pool


def stop_workers() -> None:
    """End the worker processes (the next list forks new ones)."""
    global _pool
    if _pool is not None:
        _pool.shutdown(wait=False, cancel_futures=True)
    _pool = None


def _ignore_stop_signals() -> None:
    """The parent decides when to stop; a worker's pour is never half-done by a signal to the group."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_IGN)


def _pour_one(policy: Policy, task: PourTask, seed: int, rig_settings: RigSettings, loop: LoopConfig,
              kind: str, env: dict[str, str | None]) -> Trial:
    """One pour in a worker (the parent writes the trial)."""
    for name, value in env.items():  # the parent's as of now, not as of the fork
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    return pour_on(make_rig(rig_settings, task, seed), policy, task, loop=loop, kind=kind, seed=seed)
