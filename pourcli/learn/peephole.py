"""The peephole LSTM network for training, with a hand-written BPTT.

Under autograd a Python loop over 520 steps builds ~15 tiny nodes per step, and the per-op
overhead dominates. `PeepholeLSTMFunction` instead runs the forward loop without autograd,
computes every factor of the backward pass that does not depend on the incoming gradient in a
few whole-sequence ops, and leaves only six small ops per step in the backward recurrence. Each
step's one matmul takes [h(t-1); x(t)] (inputs and recurrent weights together), and the weight
gradients are one batched matmul.

Sequences are time-major (T, B, features), right-padded; the cell is causal, so padding after a
sequence's end never reaches its valid steps, and only the loss needs a mask. Given the sequences'
lengths, the cell skips most of the padding: it runs in stretches of steps, each on the leading
columns up to the last sequence still going, so a batch sorted longest first (as `dataset.pad`
makes it) computes little more than its valid steps.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

from pourcli.policy.lstm import N_FEATURES


@contextmanager
def _one_thread() -> Iterator[None]:
    """Per-step matmuls are tiny: a second thread only adds sync cost (addmm 8.4 -> 4.7 us on 1 thread)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


# sigmoid(z) = (1 + tanh(z / 2)) / 2: numpy has a SIMD tanh but no sigmoid. The halving is folded
# into the i, f, o rows of the weights (and the peepholes), so one tanh call covers i, f and g.
_TANH_ARG_SCALE = (0.5, 0.5, 1.0, 0.5)  # per gate, order i, f, g, o
RUN_KEEP = 0.7  # see `runs_of`: at most ~30% of a run's work is padding (~10% for uniform lengths)


class PeepholeLSTMFunction(torch.autograd.Function):
    """h(1..T) of a zero-initialised peephole LSTM over x (T, B, I); gate order i, f, g, o.

    `segments`: (start, stop, width) runs of steps, in order, covering [0, stop of the last) with
    non-increasing widths; the steps of a run compute the leading `width` columns only, and h is 0
    for the columns (and steps) left out. None: one run of all T steps on all B columns.

    The per-step recurrences run in numpy on zero-copy views of the torch buffers: a numpy call on
    a (16 x 221) slice costs ~1.5 us against ~3-6 us for the same torch eager op. Each run has its
    own buffers, unit-major: the state (H, width) per step and the gates (steps, 4, H, width), so
    every per-step slice (a gate block, the (i, f) pair, the (i, f, g) triple) is contiguous (a
    strided view makes numpy's tanh ~2x slower). Whole-run work stays in torch.
    """

    @staticmethod
    def forward(ctx, x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o, segments=None):
        steps, batch, inputs = x.shape
        segments = ((0, steps, batch),) if segments is None else segments
        n = weight_hh.shape[1]
        scale = x.new_tensor(_TANH_ARG_SCALE).repeat_interleave(n)[:, None]  # (4H, 1)
        # [weight_hh | the i and f peepholes as diagonals | weight_ih]: they act on [h(t-1); c(t-1); x(t)]
        peep_if = torch.cat((torch.diag(peep_i), torch.diag(peep_f), x.new_zeros(2 * n, n)))
        w_cat, b_ih = torch.cat((weight_hh, peep_if, weight_ih), 1) * scale, bias[:, None] * scale
        p_o = (0.5 * peep_o[:, None]).numpy()
        out = x.new_zeros(steps, n, batch)
        runs = []
        with _one_thread():
            for start, stop, width in segments:
                length = stop - start
                gates = x.new_empty(length, 4 * n, width).copy_(b_ih)
                # hx[k] = [h(start + k - 1); c(start + k - 1); x(start + k)]: one matmul per step
                hx = x.new_empty(length + 1, 2 * n + inputs, width)
                hx[:length, 2 * n :] = x[start:stop, :width].transpose(1, 2)
                hx[length, 2 * n :] = 0.0
                # the state carried over from the (wider) run before, or zero
                hx[0, : 2 * n] = runs[-1][1][-1, : 2 * n, :width] if runs else 0.0
                tanh_c = x.new_empty(length, n, width)
                _forward_run(gates, hx, tanh_c, w_cat, p_o)
                out[start:stop, :, :width] = hx[1:, :n]
                runs.append((gates.view(length, 4, n, width), hx, tanh_c))
        ctx.save_for_backward(x, weight_ih, weight_hh, peep_i, peep_f, peep_o)
        ctx.runs, ctx.segments = runs, segments
        return out.transpose(1, 2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, weight_ih, weight_hh, peep_i, peep_f, peep_o = ctx.saved_tensors
        grad_h_all = grad_out.transpose(1, 2)  # (T, H, B); contiguous when it comes from PouringNet
        n = weight_hh.shape[1]
        grad_x = torch.zeros_like(x) if ctx.needs_input_grad[0] else None
        grad_w_ih, grad_w_hh = torch.zeros_like(weight_ih), torch.zeros_like(weight_hh)
        grad_bias, grad_p_i, grad_p_f, grad_p_o = (x.new_zeros(4 * n), *(torch.zeros_like(peep_i) for _ in range(3)))
        dh_in = carry_in = None  # what the first step of the run after hands back to the run before
        with _one_thread():
            for (start, stop, width), (gates, hx, tanh_c) in zip(
                reversed(ctx.segments), reversed(ctx.runs), strict=True
            ):
                grad_h = grad_h_all[start:stop, :, :width].contiguous()
                carry = x.new_zeros(n, width)
                if dh_in is not None:
                    grad_h[-1, :, : dh_in.shape[1]] += dh_in
                    carry[:, : carry_in.shape[1]] = carry_in
                c_prev, c = hx[:-1, n : 2 * n], hx[1:, n : 2 * n]
                grad_a = _backward_run(gates, c_prev, tanh_c, grad_h, carry, weight_hh, peep_i, peep_f, peep_o)
                da_all = grad_a.view(stop - start, 4 * n, width)
                dh_in, carry_in = weight_hh.t() @ da_all[0], carry
                if grad_x is not None:
                    grad_x[start:stop, :width] = torch.matmul(weight_ih.t(), da_all).transpose(1, 2)
                grad_w = torch.bmm(da_all, hx[:-1].transpose(1, 2)).sum(0)  # d w_cat
                grad_w_hh += grad_w[:, :n]
                grad_p_i += grad_w[:n, n : 2 * n].diagonal()
                grad_p_f += grad_w[n : 2 * n, n : 2 * n].diagonal()
                grad_w_ih += grad_w[:, 2 * n :]
                grad_bias += da_all.sum((0, 2))
                grad_p_o += (grad_a[:, 3] * c).sum((0, 2))
        return grad_x, grad_w_ih, grad_w_hh, grad_bias, grad_p_i, grad_p_f, grad_p_o, None


def _forward_run(gates, hx, tanh_c, w_cat, p_o) -> None:
    """The recurrence over one run, in place: gates (steps, 4H, width) in biases, out activations;
    h and c of each step k in hx[k + 1, :2H] and tanh(c) in tanh_c[k]."""
    steps, _, width = gates.shape
    n = tanh_c.shape[1]
    a = gates.view(steps, 4, n, width).numpy()
    h_all, c_all, tc = hx[:, :n].numpy(), hx[:, n : 2 * n].numpy(), tanh_c.numpy()
    tmp = np.empty((n, width), a.dtype)
    a_steps, hx_steps = gates.unbind(0), hx.unbind(0)
    for t in range(steps):
        c_prev, c = c_all[t], c_all[t + 1]
        i, f, g, o = a[t]
        a_if, a_ifg = a[t, :2], a[t, :3]
        a_steps[t].addmm_(w_cat, hx_steps[t])  # with the i and f peepholes
        np.tanh(a_ifg, out=a_ifg)
        np.multiply(a_if, 0.5, out=a_if)
        np.add(a_if, 0.5, out=a_if)  # now sigmoid of the i, f pre-activations
        np.multiply(f, c_prev, out=c)
        np.multiply(i, g, out=tmp)
        np.add(c, tmp, out=c)
        np.multiply(p_o, c, out=tmp)
        np.add(o, tmp, out=o)
        np.tanh(o, out=o)
        np.multiply(o, 0.5, out=o)
        np.add(o, 0.5, out=o)
        np.tanh(c, out=tc[t])
        np.multiply(o, tc[t], out=h_all[t + 1])


def _backward_run(gates, c_prev, tanh_c, grad_h, carry, weight_hh, peep_i, peep_f, peep_o) -> torch.Tensor:
    """d loss / d pre-activations (steps, 4, H, width) of one run, given dh of its steps (including
    what later runs hand back); `carry` enters as the dc that flows back into the run's last step
    and leaves as the one that flows out of its first step into c of the step before."""
    steps, n, width = tanh_c.shape
    i, f, g, o = gates.unbind(1)  # the activations
    sig_bw, tanh_bw = torch.ops.aten.sigmoid_backward, torch.ops.aten.tanh_backward
    # The factors that turn dh(t) and dc(t) into gate gradients, for all steps at once
    # (sigmoid_backward(g, s) = g s (1 - s), tanh_backward(g, t) = g (1 - t^2), one kernel each):
    #   d a_o = dh k_o;  dc = dh k_c + carry;  carry(t-1) = dc k_carry;  d a_{i,f,g} = dc k_ifg.
    k_o = sig_bw(tanh_c, o)
    k_c = tanh_bw(o, tanh_c).addcmul_(k_o, peep_o[:, None])
    k_ifg = gates.new_empty(steps, 3, n, width)
    k_i, k_f, k_g = k_ifg.unbind(1)
    torch.ops.aten.sigmoid_backward.grad_input(g, i, grad_input=k_i)
    torch.ops.aten.sigmoid_backward.grad_input(c_prev, f, grad_input=k_f)
    torch.ops.aten.tanh_backward.grad_input(i, g, grad_input=k_g)
    k_carry = torch.addcmul(f, k_i, peep_i[:, None]).addcmul_(k_f, peep_f[:, None])
    grad_a = gates.new_empty(steps, 4, n, width)
    da = grad_a.numpy()
    kc, kcarry, kifg, ko = k_c.numpy(), k_carry.numpy(), k_ifg.numpy(), k_o.numpy()
    weight_hh_t = weight_hh.t()
    dh_t = grad_h[steps - 1].clone()
    dh, cy = dh_t.numpy(), carry.numpy()
    dc = np.empty_like(dh)
    da_steps, gh_steps = grad_a.view(steps, 4 * n, width).unbind(0), grad_h.unbind(0)
    for t in range(steps - 1, -1, -1):
        if t < steps - 1:
            torch.addmm(gh_steps[t], weight_hh_t, da_steps[t + 1], out=dh_t)
        np.multiply(dh, kc[t], out=dc)
        np.add(dc, cy, out=dc)
        np.multiply(dc, kcarry[t], out=cy)
        np.multiply(dc, kifg[t], out=da[t, :3])
        np.multiply(dh, ko[t], out=da[t, 3])
    return grad_a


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
        """x (T, B, I) -> h (T, B, H); with `lengths`, only the runs of `runs_of` are computed (h = 0
        elsewhere): every sequence's own steps, and a little of the padding."""
        return PeepholeLSTMFunction.apply(
            x, self.weight_ih, self.weight_hh, self.bias, self.peep_i, self.peep_f, self.peep_o,
            None if lengths is None else runs_of(lengths, x.shape[0]),
        )


def runs_of(lengths: Sequence[int], steps: int, keep: float = RUN_KEEP) -> tuple[tuple[int, int, int], ...]:
    """(start, stop, width) runs that cover every column's valid steps and little of the padding.

    A step needs the columns up to the last one whose sequence is still going (all of them in a
    batch sorted longest first, fewer further on); a new, narrower run starts once that is at most
    `keep` of the current run's width. Each run costs a few whole-run ops, so widths shrink in steps.
    """
    need = np.zeros(steps + 1, dtype=np.int64)  # need[t]: 1 + the last column with length > t
    for column, length in enumerate(lengths):
        need[: min(int(length), steps)] = column + 1
    if need[0] == 0:
        return ()
    runs, start = [], 0
    for t in range(1, steps + 1):
        if need[t] == 0 or (need[t] < need[start] and need[t] <= keep * need[start]):
            runs.append((start, t, int(need[start])))
            if need[t] == 0:
                break
            start = t
    return tuple(runs)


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
        """x (T, B, I) -> y (T, B); with `lengths`, most of the padding is skipped (y = bias there)."""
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
