"""The peephole LSTM network for training, with a hand-written BPTT.

Under autograd a Python loop over 520 steps builds ~15 tiny nodes per step, and the per-op
overhead dominates. `PeepholeLSTMFunction` instead runs the forward loop without autograd,
computes every factor of the backward pass that does not depend on the incoming gradient in a
few whole-sequence ops, and leaves only six small ops per step in the backward recurrence. The input
projection for all steps is one matmul, and so are the weight gradients.

Sequences are time-major (T, B, features), right-padded; the cell is causal, so padding after a
sequence's end never reaches its valid steps, and only the loss needs a mask.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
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


class PeepholeLSTMFunction(torch.autograd.Function):
    """h(1..T) of a zero-initialised peephole LSTM over x (T, B, I); gate order i, f, g, o.

    The per-step recurrences run in numpy on zero-copy views of the torch buffers: a numpy call on
    a (16 x 221) slice costs ~1.5 us against ~3-6 us for the same torch eager op. The state is
    unit-major, (H, B) per step, and the gates (T, 4, H, B), so every per-step slice (a gate block,
    the (i, f) pair, the (i, f, g) triple) is contiguous. Whole-sequence work stays in torch.
    """

    @staticmethod
    def forward(ctx, x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o):
        steps, batch, _ = x.shape
        n = weight_hh.shape[1]
        scale = x.new_tensor(_TANH_ARG_SCALE).repeat_interleave(n)[:, None]  # (4H, 1)
        # The input part of every step's pre-activations in one batched matmul.
        gates = torch.matmul(weight_ih * scale, x.transpose(1, 2)).add_(bias[:, None] * scale)
        cells = x.new_zeros(steps + 1, n, batch)  # cells[t + 1] = c(t); cells[0] = 0
        hidden = x.new_zeros(steps + 1, n, batch)  # likewise h
        tanh_c = x.new_empty(steps, n, batch)
        a = gates.view(steps, 4, n, batch).numpy()
        c_all, h_all, tc = cells.numpy(), hidden.numpy(), tanh_c.numpy()
        w_hh = weight_hh * scale
        p_if = (0.5 * torch.stack((peep_i, peep_f))[:, :, None]).numpy()  # (2, H, 1)
        p_o = (0.5 * peep_o[:, None]).numpy()
        tmp_if = np.empty((2, n, batch), a.dtype)
        tmp = tmp_if[0]
        a_steps, h_steps = gates.unbind(0), hidden.unbind(0)
        with _one_thread():
            for t in range(steps):
                c_prev, c = c_all[t], c_all[t + 1]
                i, f, g, o = a[t]
                a_if, a_ifg = a[t, :2], a[t, :3]
                a_steps[t].addmm_(w_hh, h_steps[t])
                np.multiply(p_if, c_prev, out=tmp_if)
                np.add(a_if, tmp_if, out=a_if)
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
        ctx.save_for_backward(x, weight_ih, weight_hh, peep_i, peep_f, peep_o)
        ctx.activations = (gates.view(steps, 4, n, batch), cells, hidden, tanh_c)
        return hidden[1:].transpose(1, 2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, weight_ih, weight_hh, peep_i, peep_f, peep_o = ctx.saved_tensors
        gates, cells, hidden, tanh_c = ctx.activations  # gates hold the activations i, f, g, o
        steps, n, batch = tanh_c.shape
        grad_h = grad_out.transpose(1, 2).contiguous()  # (T, H, B); free when it comes from PouringNet
        i, f, g, o = gates.unbind(1)
        c_prev, c = cells[:-1], cells[1:]
        sig_bw, tanh_bw = torch.ops.aten.sigmoid_backward, torch.ops.aten.tanh_backward
        # The factors that turn dh(t) and dc(t) into gate gradients, for all steps at once
        # (sigmoid_backward(g, s) = g s (1 - s), tanh_backward(g, t) = g (1 - t^2), one kernel each):
        #   d a_o = dh k_o;  dc = dh k_c + carry;  carry(t-1) = dc k_carry;  d a_{i,f,g} = dc k_ifg.
        k_o = sig_bw(tanh_c, o)
        k_c = tanh_bw(o, tanh_c).addcmul_(k_o, peep_o[:, None])
        k_ifg = gates.new_empty(steps, 3, n, batch)
        k_i, k_f, k_g = k_ifg.unbind(1)
        torch.ops.aten.sigmoid_backward.grad_input(g, i, grad_input=k_i)
        torch.ops.aten.sigmoid_backward.grad_input(c_prev, f, grad_input=k_f)
        torch.ops.aten.tanh_backward.grad_input(i, g, grad_input=k_g)
        k_carry = torch.addcmul(f, k_i, peep_i[:, None]).addcmul_(k_f, peep_f[:, None])
        grad_a = gates.new_empty(steps, 4, n, batch)
        da = grad_a.numpy()
        kc, kcarry, kifg, ko = k_c.numpy(), k_carry.numpy(), k_ifg.numpy(), k_o.numpy()
        weight_hh_t = weight_hh.t()
        dh_t = grad_h[steps - 1].clone()
        dh = dh_t.numpy()
        dc = np.empty_like(dh)
        carry = np.zeros_like(dh)
        da_steps, gh_steps = grad_a.view(steps, 4 * n, batch).unbind(0), grad_h.unbind(0)
        with _one_thread():
            for t in range(steps - 1, -1, -1):
                if t < steps - 1:
                    torch.addmm(gh_steps[t], weight_hh_t, da_steps[t + 1], out=dh_t)
                np.multiply(dh, kc[t], out=dc)
                np.add(dc, carry, out=dc)
                np.multiply(dc, kcarry[t], out=carry)
                np.multiply(dc, kifg[t], out=da[t, :3])
                np.multiply(dh, ko[t], out=da[t, 3])
        da_all = grad_a.view(steps, 4 * n, batch)
        grad_x = torch.matmul(weight_ih.t(), da_all).transpose(1, 2) if ctx.needs_input_grad[0] else None
        grad_w_ih = torch.bmm(da_all, x).sum(0)
        grad_w_hh = torch.bmm(da_all, hidden[:-1].transpose(1, 2)).sum(0)
        grad_bias = da_all.sum((0, 2))
        da_i, da_f, _, da_o = grad_a.unbind(1)
        grad_p_i = (da_i * c_prev).sum((0, 2))
        grad_p_f = (da_f * c_prev).sum((0, 2))
        grad_p_o = (da_o * c).sum((0, 2))
        return grad_x, grad_w_ih, grad_w_hh, grad_bias, grad_p_i, grad_p_f, grad_p_o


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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (T, B, I) -> h (T, B, H)."""
        return PeepholeLSTMFunction.apply(
            x, self.weight_ih, self.weight_hh, self.bias, self.peep_i, self.peep_f, self.peep_o
        )


class PouringNet(nn.Module):
    """x(t) (normalized) -> peephole LSTM -> dropout -> linear head -> omega(t) (normalized)."""

    def __init__(self, hidden_size: int = 16, dropout: float = 0.5, input_size: int = N_FEATURES) -> None:
        super().__init__()
        self.cell = PeepholeLSTM(input_size, hidden_size)
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.dropout_p = dropout
        self.head = nn.Linear(hidden_size, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (T, B, I) -> y (T, B)."""
        h = self.cell(x).transpose(1, 2)  # (T, H, B): the cell's own memory layout, no copy either way
        if self.training and self.dropout_p > 0:
            # rand < p is ~3x faster than nn.Dropout's bernoulli_ here (7 vs 22 ms per epoch).
            keep = torch.rand_like(h) >= self.dropout_p
            h = h * keep.to(h.dtype).mul_(1.0 / (1.0 - self.dropout_p))
        return torch.matmul(self.head.weight, h).squeeze(1) + self.head.bias
