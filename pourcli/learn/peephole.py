"""The peephole LSTM network for training, with a hand-written BPTT.

Under autograd a Python loop over 520 steps builds ~15 tiny nodes per step, and the per-op
overhead dominates. `PeepholeLSTMFunction` instead runs the forward loop without autograd,
computes every factor of the backward pass that does not depend on the incoming gradient in a
few whole-sequence ops, and leaves only five ops per step in the backward recurrence. The input
projection for all steps is one matmul, and so are the weight gradients.

Sequences are time-major (T, B, features), right-padded; the cell is causal, so padding after a
sequence's end never reaches its valid steps, and only the loss needs a mask.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn
from torch.autograd.function import once_differentiable

from pourcli.policy.lstm import N_FEATURES


@contextmanager
def _one_thread() -> Iterator[None]:
    """Per-step ops are tiny: a second thread only adds sync cost (addmm 8.4 -> 4.7 us on 1 thread)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class PeepholeLSTMFunction(torch.autograd.Function):
    """h(1..T) of a zero-initialised peephole LSTM over x (T, B, I); gate order i, f, g, o.

    Internally the state is unit-major, (H, B) per step, and the gates (T, 4, H, B): every
    per-step slice (a gate block, the (i, f) pair) is then contiguous, which the elementwise
    kernels run several times faster on than on strided views.
    """

    @staticmethod
    def forward(ctx, x, weight_ih, weight_hh, bias, peep_i, peep_f, peep_o):
        steps, batch, _ = x.shape
        n = weight_hh.shape[1]
        # The input part of every step's pre-activations in one batched matmul.
        gates = torch.matmul(weight_ih, x.transpose(1, 2)).add_(bias[:, None]).view(steps, 4, n, batch)
        cells = x.new_empty(steps + 1, n, batch)  # cells[t + 1] = c(t); cells[0] = 0
        hidden = x.new_empty(steps + 1, n, batch)  # likewise h
        cells[0] = 0.0
        hidden[0] = 0.0
        tanh_c = x.new_empty(steps, n, batch)
        peep_if = torch.stack((peep_i, peep_f))[:, :, None]  # (2, H, 1)
        peep_o_col = peep_o[:, None]
        # unbind makes all the per-step views in one call instead of several indexing ops per step.
        a_all = gates.view(steps, 4 * n, batch).unbind(0)
        a_if, a_i, a_f = gates[:, :2].unbind(0), gates[:, 0].unbind(0), gates[:, 1].unbind(0)
        a_g, a_o = gates[:, 2].unbind(0), gates[:, 3].unbind(0)
        c_steps, h_steps, tc_steps = cells.unbind(0), hidden.unbind(0), tanh_c.unbind(0)
        with _one_thread():
            for t in range(steps):
                c_prev, c = c_steps[t], c_steps[t + 1]
                a_all[t].addmm_(weight_hh, h_steps[t])
                a_if[t].addcmul_(c_prev, peep_if).sigmoid_()
                a_g[t].tanh_()
                torch.mul(a_f[t], c_prev, out=c)
                c.addcmul_(a_i[t], a_g[t])
                a_o[t].addcmul_(c, peep_o_col).sigmoid_()
                torch.tanh(c, out=tc_steps[t])
                torch.mul(a_o[t], tc_steps[t], out=h_steps[t + 1])
        ctx.save_for_backward(x, weight_ih, weight_hh, peep_i, peep_f, peep_o)
        ctx.activations = (gates, cells, hidden, tanh_c)
        return hidden[1:].transpose(1, 2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, weight_ih, weight_hh, peep_i, peep_f, peep_o = ctx.saved_tensors
        gates, cells, hidden, tanh_c = ctx.activations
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
        dh = grad_h.new_empty(n, batch)
        dc = grad_h.new_empty(n, batch)
        carry = grad_h.new_zeros(n, batch)
        weight_hh_t = weight_hh.t()
        da_all = grad_a.view(steps, 4 * n, batch).unbind(0)
        da_ifg, da_o = grad_a[:, :3].unbind(0), grad_a[:, 3].unbind(0)
        gh, kc, kcarry, kifg, ko = grad_h.unbind(0), k_c.unbind(0), k_carry.unbind(0), k_ifg.unbind(0), k_o.unbind(0)
        with _one_thread():
            for t in range(steps - 1, -1, -1):
                if t == steps - 1:
                    dh.copy_(gh[t])
                else:
                    torch.addmm(gh[t], weight_hh_t, da_all[t + 1], out=dh)
                torch.addcmul(carry, dh, kc[t], out=dc)
                torch.mul(dc, kcarry[t], out=carry)
                torch.mul(dc, kifg[t], out=da_ifg[t])
                torch.mul(dh, ko[t], out=da_o[t])
        da = grad_a.view(steps, 4 * n, batch)
        grad_x = torch.matmul(weight_ih.t(), da).transpose(1, 2) if ctx.needs_input_grad[0] else None
        grad_w_ih = torch.bmm(da, x).sum(0)
        grad_w_hh = torch.bmm(da, hidden[:-1].transpose(1, 2)).sum(0)
        grad_bias = da.sum((0, 2))
        da_i, da_f, _, da_o_all = grad_a.unbind(1)
        grad_p_i = (da_i * c_prev).sum((0, 2))
        grad_p_f = (da_f * c_prev).sum((0, 2))
        grad_p_o = (da_o_all * c).sum((0, 2))
        return grad_x, grad_w_ih, grad_w_hh, grad_bias, grad_p_i, grad_p_f, grad_p_o


class PeepholeLSTM(nn.Module):
    """One layer of peephole LSTM units; parameters named as DESIGN.md fixes them."""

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
