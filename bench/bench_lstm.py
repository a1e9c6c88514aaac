"""Benchmark: one full-batch training epoch of the peephole LSTM against torch.nn.LSTM.

An epoch is forward, masked per-trial MSE, backward and an Adam step on one padded batch of
221 sequences x 520 steps x 6 inputs (16 units, dropout 0.5, linear head), as in training.
The baseline, nn.LSTM (no peepholes, oneDNN kernel), runs on the same batch in the same run.
The peephole net runs twice: on the whole padded batch, and told the lengths (the batch sorted
longest first, as `dataset.pad` makes it), so it skips the padding as training does.
The peephole net's epoch split in two column groups on two threads (training's default for a large
batch) is also timed against the same epoch as one group, on the scratch batch, on a wide one
(800 x 400) and on the wine batch. Everything runs with OpenBLAS on one thread, as training does.
Then one GSSP fine-tune epoch (`learn.train.fit`'s loop) on a batch shaped like batch GSSP's wine
practices, phase by phase, and the per-epoch copy of the best weights as it was (deepcopy) and is
(clone), in the same run; with `--against DIR` (another checkout, e.g. `git worktree add /tmp/before
main`) also its `learn/peephole.py` and `learn/cell_kernels.py` on the same batch, the two taking turns
in blocks of epochs, and the ratio. Also times the numpy policy's per-tick inference.
Run: .venv/bin/python bench/bench_lstm.py [--against DIR]
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
import torch
from torch import nn

from pourcli.cpu import cores
from pourcli.learn import peephole
from pourcli.learn.peephole import PouringNet, one_blas_thread
from pourcli.policy.base import Observation
from pourcli.policy.lstm import LSTMPolicy, Normalization, PeepholeWeights


class TorchLSTM(nn.Module):
    """nn.LSTM (no peepholes) with the peephole cell's call signature: x (T, B, I) -> h (T, B, H)."""

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(input_size, hidden_size)

    def forward(self, x: torch.Tensor, lengths: list[int] | None = None) -> torch.Tensor:
        return self.lstm(x)[0]  # the baseline always runs the whole padded batch


class TorchDropoutNet(PouringNet):
    """The cell, then dropout and the head in torch: nn.Dropout (bernoulli_), the research's setup."""

    def __init__(self) -> None:
        super().__init__()
        self.torch_dropout = nn.Dropout(0.5)

    def forward(self, x: torch.Tensor, lengths: list[int] | None = None) -> torch.Tensor:
        h = self.cell(x, lengths)
        return self.head(self.torch_dropout(h)).squeeze(-1)


class RandDropoutNet(TorchDropoutNet):
    """The cell, then dropout and the head in torch, the mask drawn as rand >= p (~3x faster than bernoulli_):
    how PouringNet ran before its dropout and head moved into the kernels, the baseline cell's fast dropout."""

    def forward(self, x: torch.Tensor, lengths: list[int] | None = None) -> torch.Tensor:
        h = self.cell(x, lengths)
        keep = torch.rand_like(h) >= self.dropout_p
        return self.head(h * keep.to(h.dtype).mul_(1.0 / (1.0 - self.dropout_p))).squeeze(-1)


def make_net(cell: str, dropout: str) -> PouringNet:
    """The same network (dropout, head, loss) around either cell, so only the cell differs; "fast" dropout is
    the peephole net's own (in its kernels, `PouringNet`) and `RandDropoutNet`'s around nn.LSTM."""
    if cell == "peephole":
        return PouringNet() if dropout == "fast" else TorchDropoutNet()
    net = RandDropoutNet() if dropout == "fast" else TorchDropoutNet()
    net.cell = TorchLSTM(6, 16)
    return net


# Ticks of the 36 practices of `pour gssp --mode batch --container wine-bottle --seed 0` (28 train, 8 validate).
WINE_PRACTICE_TICKS = (
    1412, 1361, 1345, 1340, 1331, 1331, 1315, 1308, 1222, 1214, 1201, 1109, 1108, 948, 928, 925, 922, 896,
    842, 777, 774, 773, 741, 734, 732, 720, 717, 710, 704, 702, 691, 690, 657, 643, 427, 425,
)


def padded_batch(
    steps: int, batch: int, seed: int = 0, lengths: tuple[int, ...] | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[int]]:
    """x, y, loss weights and lengths (random, or the given ones), the columns sorted longest first."""
    g = torch.Generator().manual_seed(seed)
    if lengths is None:
        lengths = torch.randint(steps // 3, steps + 1, (batch,), generator=g)
        lengths[0] = steps
    else:
        lengths = torch.tensor(lengths)
    lengths = lengths.sort(descending=True).values
    x = torch.randn(steps, batch, 6, generator=g)
    y = torch.randn(steps, batch, generator=g)
    mask = (torch.arange(steps)[:, None] < lengths[None, :]).float()
    weights = mask / (lengths.float() * batch)  # per-trial mean, then the mean over trials
    return x * mask[..., None], y * mask, weights, lengths.tolist()


def epoch_timer(
    model: nn.Module, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, lengths: list[int] | None = None
) -> Callable[[], None]:
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    args = (x,) if lengths is None else (x, lengths)

    def epoch() -> None:
        opt.zero_grad(set_to_none=True)
        loss = (w * (model(*args) - y) ** 2).sum()
        loss.backward()
        opt.step()

    return epoch


def interleaved_median_ms(a: Callable[[], None], b: Callable[[], None], repeats: int) -> tuple[float, float]:
    """Median ms of a and of b, timed alternately so drifts in machine load hit both alike."""
    for _ in range(2):
        a()
        b()
    times_a, times_b = [], []
    for _ in range(repeats):
        for fn, times in ((a, times_a), (b, times_b)):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times_a), 1000 * statistics.median(times_b)


def split_against_whole_ms(x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, lengths: list[int],
                           repeats: int) -> tuple[float, float]:
    """Median ms of a peephole epoch (padding skipped) with its pass split in column groups, and as one group."""
    torch.manual_seed(0)
    epoch = epoch_timer(PouringNet().train(), x, y, w, lengths)
    default = peephole.SPLIT_MIN_ROWS

    def with_threshold(rows: int) -> Callable[[], None]:
        def run() -> None:
            peephole.SPLIT_MIN_ROWS = rows
            try:
                epoch()
            finally:
                peephole.SPLIT_MIN_ROWS = default
        return run

    return interleaved_median_ms(with_threshold(default), with_threshold(2**62), repeats)


PHASES = ("forward (training + validation pass)", "loss + backward", "Adam step", "best weights: deepcopy (before)",
          "best weights: clone (now)")


def fine_tune_epoch(net_class: type[PouringNet]) -> Callable[[], list[float]]:
    """One fine-tune epoch as `fit` runs it, on a wine-practice-shaped batch: ms of each of PHASES."""
    steps = WINE_PRACTICE_TICKS[0]
    x, y, w, lengths = padded_batch(steps, len(WINE_PRACTICE_TICKS), lengths=WINE_PRACTICE_TICKS)
    torch.manual_seed(0)
    net = net_class().train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    live = net.state_dict()

    def epoch() -> list[float]:
        t = [time.perf_counter()]
        y_train, _ = net.forward_pair(x, lengths)
        t.append(time.perf_counter())
        opt.zero_grad(set_to_none=True)
        (w * (y_train - y) ** 2).sum().backward()
        t.append(time.perf_counter())
        opt.step()
        t.append(time.perf_counter())
        copy.deepcopy(net.state_dict())
        t.append(time.perf_counter())
        {name: v.clone() for name, v in live.items()}
        t.append(time.perf_counter())
        return [1000 * (b - a) for a, b in zip(t, t[1:], strict=False)]

    return epoch


def fine_tune_phases_ms(net_classes: dict[str, type[PouringNet]], repeats: int) -> dict[str, dict[str, float]]:
    """Median ms per phase of a fine-tune epoch for each network, in blocks of epochs taking turns: drifts in
    machine load hit all alike, and within a block the epochs run back to back as in `fit` (epochs of two
    networks strictly alternating evict each other's ~35 MB of saved state from the cache)."""
    epochs = {name: fine_tune_epoch(cls) for name, cls in net_classes.items()}
    times: dict[str, list[list[float]]] = {name: [] for name in epochs}
    block = 4
    for _ in range(-(-repeats // block)):
        for name, epoch in epochs.items():
            epoch()  # the block's first: warm-up (and the kernels' compile, if not cached)
            times[name] += [epoch() for _ in range(block)]
    return {name: {phase: statistics.median(r[i] for r in rs) for i, phase in enumerate(PHASES)}
            for name, rs in times.items()}


def load_net_class(checkout: Path) -> type[PouringNet]:
    """`PouringNet` of another checkout's learn/peephole.py, on its own learn/cell_kernels.py (the rest of
    pourcli is this one's)."""
    learn = sys.modules["pourcli.learn"]
    ours, cache_dir = learn.cell_kernels, numba.config.CACHE_DIR
    # Its kernels compile into a cache of the bench's own: under another module name, they would leave entries
    # in the checkout's __pycache__ that its own pourcli then cannot load.
    numba.config.CACHE_DIR = str(Path(tempfile.gettempdir()) / "pourcli-bench-numba")
    modules = {}
    try:
        for name in ("cell_kernels", "peephole"):
            path = checkout / "pourcli" / "learn" / f"{name}.py"
            spec = importlib.util.spec_from_file_location(f"against_{name}", path)
            modules[name] = sys.modules[spec.name] = importlib.util.module_from_spec(spec)  # numba's cache imports it
            spec.loader.exec_module(modules[name])
            learn.cell_kernels = modules["cell_kernels"]  # what its peephole.py imports
    finally:
        learn.cell_kernels, numba.config.CACHE_DIR = ours, cache_dir
    return modules["peephole"].PouringNet


def inference_latency_us(n_ticks: int) -> tuple[float, float]:
    net = PouringNet()
    weights = PeepholeWeights.from_state_dict(net.state_dict())
    policy = LSTMPolicy(weights, Normalization(mean=(0.0,) * 6, std=(1.0,) * 6), "bench")
    rng = np.random.default_rng(0)
    obs = [
        Observation(t_s=k / 60, angle_deg=float(a), weight_g=float(f))
        for k, (a, f) in enumerate(rng.normal(size=(n_ticks, 2)))
    ]
    times = np.empty(n_ticks)
    for k, o in enumerate(obs):
        t0 = time.perf_counter_ns()
        policy.step(o)
        times[k] = time.perf_counter_ns() - t0
    return float(np.median(times) / 1000), float(np.percentile(times, 99) / 1000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--threads", type=int, default=1)  # as training (TrainConfig.threads)
    parser.add_argument("--steps", type=int, default=520)
    parser.add_argument("--batch", type=int, default=221)
    parser.add_argument("--against", type=Path, help="another checkout whose learn/peephole.py to time alongside")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    x, y, w, lengths = padded_batch(args.steps, args.batch)
    valid = sum(lengths) / (args.steps * args.batch)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch} x {args.steps} steps x 6, "
          f"{valid:.0%} of the steps valid")
    print("ms per epoch (forward, masked loss, backward, Adam), median; ratio = peephole / nn.LSTM")
    for dropout in ("fast", "torch"):
        for skip in (False, True):
            ours = epoch_timer(make_net("peephole", dropout), x, y, w, lengths if skip else None)
            base = epoch_timer(make_net("nn.LSTM", dropout), x, y, w)
            ms_ours, ms_base = interleaved_median_ms(ours, base, args.repeats)
            print(
                f"dropout={dropout:5s} {'skip padding' if skip else 'whole batch '}  peephole {ms_ours:6.1f}   "
                f"nn.LSTM {ms_base:6.1f}   ratio {ms_ours / ms_base:4.2f}x (goal <= 1.0x)   "
                f"2000 epochs: {2000 * ms_ours / 60000:.1f} min"
            )
    wine = padded_batch(WINE_PRACTICE_TICKS[0], len(WINE_PRACTICE_TICKS), lengths=WINE_PRACTICE_TICKS)
    for name, batch in ((f"scratch batch {args.batch} x {args.steps}", (x, y, w, lengths)),
                        ("wide batch 800 x 400", padded_batch(400, 800)),
                        (f"wine batch {len(WINE_PRACTICE_TICKS)} x {WINE_PRACTICE_TICKS[0]}", wine)):
        split, whole = split_against_whole_ms(*batch, args.repeats)
        print(f"two column groups on {cores()} cores, {name}: {split:6.1f} ms, one group {whole:6.1f} ms "
              f"(ratio {split / whole:4.2f}x)")
    nets = {"this": PouringNet}
    if args.against is not None:
        nets["against"] = load_net_class(args.against)
    timed = fine_tune_phases_ms(nets, max(5, args.repeats // 3))
    steps = WINE_PRACTICE_TICKS[0]
    epoch_ms = {}
    for name, phases in timed.items():
        print(f"fine-tune epoch ({name}{'' if name == 'this' else ': ' + str(args.against)}), "
              f"{len(WINE_PRACTICE_TICKS)} wine practices x up to {steps} steps (skip padding), median ms per phase:")
        for phase, ms in phases.items():
            print(f"  {phase:38s} {ms:7.2f}")
        cell_ms = phases[PHASES[0]] + phases[PHASES[1]]
        before = cell_ms + phases[PHASES[2]] + phases[PHASES[3]]
        epoch_ms[name] = now = cell_ms + phases[PHASES[2]] + phases[PHASES[4]]
        print(f"  epoch with a better validation loss: {before:.1f} ms before, {now:.1f} ms now "
              f"(ratio {now / before:.3f}x); 300 epochs: {0.3 * now:.1f} s; "
              f"the cell: {1000 * cell_ms / steps:.0f} us/step")
    if "against" in epoch_ms:
        print(f"fine-tune epoch: this {epoch_ms['this']:.1f} ms, against {epoch_ms['against']:.1f} ms "
              f"(ratio {epoch_ms['this'] / epoch_ms['against']:.2f}x)")
    med, p99 = inference_latency_us(20000)
    print(f"numpy policy step: median {med:.1f} us, p99 {p99:.1f} us (goal p99 < 100 us)")


if __name__ == "__main__":
    with one_blas_thread():  # as training runs
        main()
