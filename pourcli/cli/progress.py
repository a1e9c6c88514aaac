"""A rich progress bar for training epochs, on stderr (stdout stays free for --json)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from pourcli.learn.train import EpochReport


@contextmanager
def epoch_progress(
    description: str, epochs: int, console: Console | None = None
) -> Iterator[Callable[[EpochReport], None]]:
    """Yields the `on_epoch` callback that advances the bar and shows the losses.

    The bar appears with the first finished epoch, so an error while loading the data prints alone.
    """
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("train {task.fields[train]}  val {task.fields[val]}  {task.fields[kept]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console or Console(stderr=True),
        refresh_per_second=5,
    )
    task = progress.add_task(description, total=epochs, train="-", val="-", kept="best -")

    def on_epoch(r: EpochReport) -> None:
        if not progress.live.is_started:
            progress.start()
        progress.update(
            task,
            completed=r.epoch,
            train=f"{r.train_loss:.4f}",
            val=f"{r.val_loss:.4f}",
            # what the model will be: the best epoch so far, or the mean of the epochs averaged so far
            kept=f"mean of {r.averaged}" if r.averaged else f"best {r.best_val_loss:.4f}@{r.best_epoch}",
        )

    try:
        yield on_epoch
    finally:
        if progress.live.is_started:  # (stopping a bar never shown printed a blank line before the error)
            progress.stop()
