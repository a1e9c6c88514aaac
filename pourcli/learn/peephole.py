"""The peephole LSTM network for training, with a hand-written BPTT in compiled step loops.

Under autograd a Python loop over 520 steps builds ~15 tiny nodes per step, and even as ~20 numpy
calls a step cost ~100-330 us against ~1-2 us of arithmetic. Both recurrences run in numba kernels
(`cell_kernels`, float64): `PeepholeLSTMFunction` is the cell alone (x -> h), `PouringNetFunction`
the whole network (x -> cell -> dropout -> head -> y, with and without dropout), h never leaving
the kernels; torch only packs the weights and hands over arrays.

Sequences are time-major (T, B, features), right-padded; the cell is causal, so padding after a
sequence's end never reaches its valid steps, and only the loss needs a mask. Given the sequences'
lengths, each step computes only the leading columns up to the last sequence still going, so a
batch sorted longest first (as `dataset.pad` makes it) computes its valid steps and no padding.
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import scipy.linalg.cython_blas  # noqa: F401  the BLAS numba's np.dot calls: loaded, so one_blas_thread reaches it
import torch
from threadpoolctl import threadpool_limits
from torch import nn
from torch.autograd.function import once_differentiable

from pourcli.cpu import cores
from pourcli.learn import cell_kernels
from pourcli.policy.lstm import N_FEATURES


class _StatePool:
    """The per-row arrays of a pass (hz, act, c, tanh_c, keep), handed back once the pass is gone.

    Fresh memory costs a page fault per 4 kB on first touch, ~1 ms a MB on this kind of machine: for
    the ~35 MB of a wine-batch pass as much as its arithmetic. Training keeps two sets alive per
    column group (epoch k's outputs live on while epoch k + 1's pass runs); at most two free sets are
    kept per shape, of the latest two shapes (a pass split in two groups has two), ~70 MB held on
    after training the wine batch, until the process ends.
    """

    def __init__(self) -> None:
        self._free: dict[tuple[int, int, int], list[tuple[np.ndarray, ...]]] = {}

    def take(self, rows: int, n: int, inputs: int) -> tuple[np.ndarray, ...]:
        free = self._free.get((rows, n, inputs))
        if free:
            return free.pop()
        return (np.empty((rows, n + inputs + 1)), np.empty((rows, 4 * n)), np.empty((rows, n)), np.empty((rows, n)),
                np.empty((rows, n), dtype=np.uint8))

    def give(self, shape: tuple[int, int, int], arrays: tuple[np.ndarray, ...]) -> None:
        free = self._free.pop(shape, [])  # popped and put back: the dict keeps the latest shapes last
        if len(free) < 2:
            free.append(arrays)
        self._free[shape] = free
        while len(self._free) > 2:
            del self._free[next(iter(self._free))]


_POOL = _StatePool()


class _Pass:
    """What a forward leaves its backward: the per-row state (back to the pool when this is collected,
    i.e. when autograd lets go of the pass), x, the float64 weights, need, off.

    The kernels' gate columns go unit by unit (i, f, g, o of unit 0, then of unit 1, ...), so that a
    step's loops run flat over its (column, unit) entries; `w_gates` is permuted so, and its
    gradient back.
    """

    def __init__(self, x: torch.Tensor, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, need) -> None:
        steps, batch, inputs = x.shape
        n = weight_hh.shape[1]
        self.need = np.full(steps, batch, dtype=np.int64) if need is None else need
        self.off = np.concatenate(([0], np.cumsum(self.need)))  # step t's rows: off[t] .. off[t + 1]
        shape = (int(self.off[-1]), n, inputs)
        self.hz, self.act, self.c, self.tanh_c, self.keep = arrays = _POOL.take(*shape)
        weakref.finalize(self, _POOL.give, shape, arrays)
        w_cat = torch.cat((weight_hh, weight_ih, bias[:, None]), 1).detach()
        # [weight_hh | weight_ih | bias]^T, column u * 4 + q = gate q's of unit u
        self.w_gates = w_cat.to(torch.float64).t()[:, _unit_major(n)].contiguous().numpy()
        self.peeps = torch.stack((peep_i, peep_f, peep_o)).detach().to(torch.float64).numpy()
        self.x, self.x_shape, self.dtype = x.detach().contiguous().numpy(), x.shape, x.dtype

    def state(self) -> tuple[np.ndarray, ...]:
        return self.hz, self.act, self.c, self.tanh_c

    def cell_grads(self, grad_w: np.ndarray, grad_peep: np.ndarray, grad_x: np.ndarray) -> tuple[torch.Tensor, ...]:
        """d x (None unless asked for), d weight_ih, d weight_hh, d bias, d peep_i, d peep_f, d peep_o."""
        n, as_dtype = self.c.shape[1], lambda a: torch.from_numpy(a).to(self.dtype)
        grad_w = grad_w[:, np.argsort(_unit_major(n))]  # back to gate-major columns
        return (as_dtype(grad_x) if grad_x.size else None, as_dtype(grad_w[n:-1].T), as_dtype(grad_w[:n].T),
                as_dtype(grad_w[-1]), *(as_dtype(g) for g in grad_peep))

    def grad_buffers(self, needs_x: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Zeroed grad_w, grad_peep, and grad_x (empty unless asked for: only gradchecks ask)."""
        return (np.zeros_like(self.w_gates), np.zeros_like(self.peeps),
                np.zeros(self.x_shape if needs_x else (0, 0, 0)))


def _unit_major(n: int) -> np.ndarray:
    """Gate-major column q * n + u of each unit-major column u * 4 + q."""
    return np.arange(4 * n).reshape(4, n).T.reshape(-1)


def _f64(t: torch.Tensor) -> np.ndarray:
    return t.detach().to(torch.float64).contiguous().numpy()


class PeepholeLSTMFunction(torch.autograd.Function):
    """h(1..T) of a zero-initialised peephole LSTM over x (T, B, I); gate order i, f, g, o.

    `need` (T,) int64, non-increasing: step t computes the leading need[t] columns only, and h is 0
    for the columns (and steps) left out. None: every step on all B columns.

    The kernels work in float64 whatever the dtype of x and the weights (the state is carried over
    up to ~1400 steps, and the cell's round-off stays far below the float32 inputs'); outputs and
    gradients come back in that dtype.
    """

    @staticmethod
    def forward(ctx, x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, need=None):
        ctx.pass_ = p = _Pass(x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, need)
        out = x.new_zeros(*x.shape[:2], weight_hh.shape[1])
        cell_kernels.forward(p.x, out.numpy(), *p.state(), p.w_gates, p.peeps, p.need, p.off)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        p = ctx.pass_
        grad_w, grad_peep, grad_x = p.grad_buffers(ctx.needs_input_grad[0])
        cell_kernels.backward(grad_w, grad_peep, grad_x, _f64(grad_out), *p.state(), p.w_gates, p.peeps, p.need, p.off)
        return *p.cell_grads(grad_w, grad_peep, grad_x), None


class PouringNetFunction(torch.autograd.Function):
    """The network's outputs over x (T, B, I), each (T, B): y with dropout and y without, from the
    peephole LSTM (as `PeepholeLSTMFunction`), dropout (keep threshold `threshold`, mask seed `seed`:
    `cell_kernels.forward_head`) and the linear head; y is the head's bias where no step ran.

    A large pass runs as `column_groups`, side by side on two cores (the kernels release the GIL):
    the columns are independent sequences, so each group is a pass of its own, group k's mask drawn
    from seed + k, and the weights' gradients are the groups' sums. One group is the pass whole."""

    @staticmethod
    def forward(ctx, x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, head_w, head_b, need, threshold, seed):
        steps, batch = x.shape[:2]
        need = np.full(steps, batch, dtype=np.int64) if need is None else need
        ctx.passes = [(cols, _Pass(x[:, cols], weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, group_need))
                      for cols, group_need in column_groups(need, batch)]
        ctx.head, ctx.threshold = _f64(torch.cat((head_w.reshape(-1), head_b))), threshold
        y = head_b.detach().to(x.dtype).expand(2, steps, batch).contiguous()
        parts = [np.ascontiguousarray(y.numpy()[:, :, cols]) for cols, _ in ctx.passes]

        def run(k: int) -> None:
            p = ctx.passes[k][1]
            cell_kernels.forward_head(p.x, parts[k], p.keep, *p.state(), p.w_gates, p.peeps, ctx.head, threshold,
                                      seed + k, p.need, p.off)

        _side_by_side(run, len(parts))
        if len(parts) > 1:  # one group wrote into y itself
            for (cols, _), part in zip(ctx.passes, parts, strict=True):
                y.numpy()[:, :, cols] = part
        return y[0], y[1]

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_kept, grad_whole):
        grad_y, needs_x = _f64(torch.stack((grad_kept, grad_whole))), ctx.needs_input_grad[0]
        grads = [(*p.grad_buffers(needs_x), np.zeros_like(ctx.head)) for _, p in ctx.passes]

        def run(k: int) -> None:
            (cols, p), (grad_w, grad_peep, grad_x, grad_head) = ctx.passes[k], grads[k]
            cell_kernels.backward_head(
                grad_w, grad_peep, grad_head, grad_x, np.ascontiguousarray(grad_y[:, :, cols]), p.keep, *p.state(),
                p.w_gates, p.peeps, ctx.head, ctx.threshold, p.need, p.off,
            )

        _side_by_side(run, len(grads))
        grad_w, grad_peep, grad_x, grad_head = grads[0]
        if len(grads) > 1:  # the weights' gradients are the groups' sums; x's, each group's columns
            grad_w, grad_peep, grad_head = (sum((g[i] for g in grads[1:]), start=grads[0][i]) for i in (0, 1, 3))
            if needs_x:
                grad_x = np.zeros((*grad_y.shape[1:], grad_x.shape[2]))
                for (cols, _), g in zip(ctx.passes, grads, strict=True):
                    grad_x[:, cols] = g[2]
        first = ctx.passes[0][1]
        n, head_grad = first.c.shape[1], torch.from_numpy(grad_head).to(first.dtype)
        return *first.cell_grads(grad_w, grad_peep, grad_x), head_grad[None, :n], head_grad[n:], None, None, None


# A pass of fewer (step, column) rows than this stays whole: starting a thread (~0.1 ms) and copying
# the groups' inputs would cost more than the second core gives back.
SPLIT_MIN_ROWS = 4096


def column_groups(need: np.ndarray, batch: int) -> list[tuple[slice, np.ndarray]]:
    """How a pass over `batch` columns, step t computing the leading need[t], is run, as (its columns,
    its need) per group. A large pass is two groups, the even and the odd columns, so a batch sorted
    longest first splits into two such batches of nearly equal work. The groups do not depend on the
    machine (a single core runs them one after the other): a seed trains the same net anywhere."""
    if batch < 2 or int(need.sum()) < SPLIT_MIN_ROWS:
        return [(slice(None), need)]
    return [(slice(0, None, 2), (need + 1) // 2), (slice(1, None, 2), need // 2)]


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """OpenBLAS on one thread while training: the step loops' products are small, and OpenBLAS's own
    threads beside the two column groups (or each other's) made a wide batch's epoch ~1.3x slower
    (`bench/bench_lstm.py`). torch's threads are `TrainConfig.threads`."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _side_by_side(run: Callable[[int], None], n: int) -> None:
    """run(0) .. run(n - 1): at once where there are the cores (the first on this thread, each other on
    a thread of its own), else one after the other. Returns once every one has ended, even on Ctrl-C
    (a group's pass takes milliseconds), then raises the first error."""
    if cores() < 2:
        for k in range(n):
            run(k)
        return
    errors: list[BaseException] = []

    def guarded(k: int) -> None:
        try:
            run(k)
        except BaseException as error:  # handed to the caller's thread below
            errors.append(error)

    started: list[threading.Thread] = []
    try:
        for k in range(1, n):
            thread = threading.Thread(target=guarded, args=(k,))
            thread.start()
            started.append(thread)
        run(0)
    finally:
        _join_all(started)
    if errors:
        raise errors[0]


def _join_all(threads: list[threading.Thread]) -> None:
    """Join every thread; a Ctrl-C while waiting is raised once all have ended."""
    interrupt: KeyboardInterrupt | None = None
    for thread in threads:
        while True:
            try:
                thread.join()
                break
            except KeyboardInterrupt as error:
                interrupt = error
    if interrupt is not None:
        raise interrupt


class PeepholeLSTM(nn.Module):
    """One layer of peephole LSTM units; parameters named as ARCHITECTURE.md "Model files" fixes them."""

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.weight_ih = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.bias = nn.Parameter(torch.empty(4 * hidden_size))
        self.peep_i = nn.Parameter(torch.empty(hidden_size))
        self.peep_f = nn.Parameter(torch.empty(hidden_size))
        self.peep_o = nn.Parameter(torch.empty(hidden_size))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # As nn.LSTM: U(-1/sqrt(H), 1/sqrt(H)) for every parameter.
        bound = 1.0 / math.sqrt(self.hidden_size)
        for p in self.parameters():
            nn.init.uniform_(p, -bound, bound)

    def forward(self, x: torch.Tensor, lengths: Sequence[int] | None = None) -> torch.Tensor:
        """x (T, B, I) -> h (T, B, H); with `lengths`, only the columns of `active_columns` are computed
        at each step (h = 0 elsewhere): every sequence's own steps, and in an unsorted batch some padding."""
        return PeepholeLSTMFunction.apply(
            x, self.weight_ih, self.weight_hh, self.bias, self.peep_i, self.peep_f, self.peep_o,
            None if lengths is None else active_columns(lengths, x.shape[0]),
        )


def active_columns(lengths: Sequence[int], steps: int) -> np.ndarray:
    """need[t] (T,) int64: 1 + the last column whose sequence is longer than t (0 once all have ended).

    The columns a step must compute; in a batch sorted longest first, exactly those still going.
    """
    need = np.zeros(steps, dtype=np.int64)
    for column, length in enumerate(lengths):
        need[: min(int(length), steps)] = column + 1
    return need


class PouringNet(nn.Module):
    """x(t) (normalized) -> peephole LSTM -> dropout -> linear head -> omega(t) (normalized)."""

    def __init__(self, hidden_size: int = 16, dropout: float = 0.5, input_size: int = N_FEATURES) -> None:
        super().__init__()
        self.cell = PeepholeLSTM(input_size, hidden_size)
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.dropout_p = dropout
        self.head = nn.Linear(hidden_size, 1)

    def forward(self, x: torch.Tensor, lengths: Sequence[int] | None = None) -> torch.Tensor:
        """x (T, B, I) -> y (T, B); with `lengths`, the padding is skipped (y = bias there)."""
        if self.training:
            return self.forward_pair(x, lengths)[0]
        return self._outputs(x, lengths, 0.0)[1]

    def forward_pair(self, x: torch.Tensor, lengths: Sequence[int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One pass of the cell, two outputs: y with dropout (as in training) and without (as in eval).

        Dropout acts after the cell, so one batch can hold the training and the validation trials.
        """
        return self._outputs(x, lengths, self.dropout_p)

    def _outputs(self, x: torch.Tensor, lengths: Sequence[int] | None, p: float) -> tuple[torch.Tensor, torch.Tensor]:
        # The mask's seed comes from torch's generator, so torch.manual_seed makes training reproducible.
        seed = int(torch.randint(0, 2**62, (1,)).item()) if p > 0 else 0
        cell = self.cell
        return PouringNetFunction.apply(
            x, cell.weight_ih, cell.weight_hh, cell.bias, cell.peep_i, cell.peep_f, cell.peep_o, self.head.weight,
            self.head.bias, None if lengths is None else active_columns(lengths, x.shape[0]),
            cell_kernels.keep_threshold(p), seed,
        )
