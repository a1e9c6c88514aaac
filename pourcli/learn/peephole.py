"""The peephole LSTM network for training, with a hand-written BPTT in compiled step loops.

Under autograd a Python loop over 520 steps builds ~15 tiny nodes per step, and even as ~20 numpy
calls a step cost ~100-330 us against ~1-2 us of arithmetic. `PeepholeLSTMFunction` runs both
recurrences in numba kernels (`cell_kernels`, float64) and does the whole-sequence work in torch:
the weight gradients are one matmul over all steps.

Sequences are time-major (T, B, features), right-padded; the cell is causal, so padding after a
sequence's end never reaches its valid steps, and only the loss needs a mask. Given the sequences'
lengths, each step computes only the leading columns up to the last sequence still going, so a
batch sorted longest first (as `dataset.pad` makes it) computes its valid steps and no padding.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

from pourcli.learn import cell_kernels
from pourcli.policy.lstm import N_FEATURES


class PeepholeLSTMFunction(torch.autograd.Function):
    """h(1..T) of a zero-initialised peephole LSTM over x (T, B, I); gate order i, f, g, o.

    `need` (T,) int64, non-increasing: step t computes the leading need[t] columns only, and h is 0
    for the columns (and steps) left out. None: every step on all B columns.

    The kernels work in float64 whatever the dtype of x and the weights (the state is carried over
    up to ~1400 steps, and the cell's round-off stays far below the float32 inputs'); outputs and
    gradients come back in that dtype. h is returned as a transposed view of a (T, H, B) tensor, the
    layout `PouringNet`'s head and dropout mask work in (so the dropout draws are those of before).
    """

    @staticmethod
    def forward(ctx, x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, need=None):
        steps, batch, inputs = x.shape
        n = weight_hh.shape[1]
        need = np.full(steps, batch, dtype=np.int64) if need is None else need
        off = np.concatenate(([0], np.cumsum(need)))  # step t's rows: off[t] .. off[t + 1]
        rows, f64 = int(off[-1]), torch.float64
        hz = torch.zeros(rows, n + inputs + 1, dtype=f64)  # [h(t-1), x(t), 1] of each row
        act = torch.empty(4, rows, n, dtype=f64)
        c, tanh_c = torch.empty(rows, n, dtype=f64), torch.empty(rows, n, dtype=f64)
        w_cat = torch.cat((weight_hh, weight_ih, bias[:, None]), 1).detach().to(f64)  # acts on hz
        peeps = torch.stack((peep_i, peep_f, peep_o)).detach().to(f64)
        out = x.new_zeros(steps, n, batch)
        cell_kernels.forward(
            x.detach().contiguous().numpy(), out.numpy(), hz.numpy(), act.numpy(), c.numpy(), tanh_c.numpy(),
            w_cat.t().contiguous().numpy(), peeps.numpy(), need, off,
        )
        ctx.kernel_state = hz, act, c, tanh_c, w_cat, peeps, need, off, x.shape, x.dtype
        return out.transpose(1, 2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        hz, act, c, tanh_c, w_cat, peeps, need, off, x_shape, dtype = ctx.kernel_state
        n = c.shape[1]
        da = torch.empty(4, len(hz), n, dtype=torch.float64)
        grad_peep = torch.empty(3, n, dtype=torch.float64)
        cell_kernels.backward(
            da.numpy(), grad_peep.numpy(), grad_out.transpose(1, 2).contiguous().numpy(), act.numpy(), c.numpy(),
            tanh_c.numpy(), w_cat[:, :n].contiguous().numpy(), peeps.numpy(), need, off,
        )
        grad_w = (da.transpose(1, 2) @ hz).view(4 * n, -1)  # d w_cat, over every computed (step, column) at once
        grad_x = None
        if ctx.needs_input_grad[0]:  # the rows back to (step, column); only gradchecks ask
            step_of = torch.from_numpy(np.repeat(np.arange(x_shape[0]), need))
            column_of = torch.arange(len(hz)) - torch.from_numpy(off[:-1])[step_of]
            grad_x = torch.zeros(x_shape, dtype=dtype)
            grad_x[step_of, column_of] = (da.transpose(0, 1).reshape(len(hz), 4 * n) @ w_cat[:, n:-1]).to(dtype)
        grads = (grad_w[:, n:-1], grad_w[:, :n], grad_w[:, -1], *grad_peep)
        return grad_x, *(g.to(dtype) for g in grads), None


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
        h = self.cell(x, lengths).transpose(1, 2)  # (T, H, B): the cell's own memory layout, no copy either way
        return self._head(self._dropout(h) if self.training else h)

    def forward_pair(self, x: torch.Tensor, lengths: Sequence[int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One pass of the cell, two outputs: y with dropout (as in training) and without (as in eval).

        Dropout acts after the cell, so one batch can hold the training and the validation trials.
        """
        h = self.cell(x, lengths).transpose(1, 2)
        return self._head(self._dropout(h)), self._head(h)

    def _dropout(self, h: torch.Tensor) -> torch.Tensor:
        if self.dropout_p == 0:
            return h
        # rand < p is ~3x faster than nn.Dropout's bernoulli_ here (7 vs 22 ms per epoch).
        keep = torch.rand_like(h) >= self.dropout_p
        return h * keep.to(h.dtype).mul_(1.0 / (1.0 - self.dropout_p))

    def _head(self, h: torch.Tensor) -> torch.Tensor:
        return torch.matmul(self.head.weight, h).squeeze(1) + self.head.bias
