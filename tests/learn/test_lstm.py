"""The peephole LSTM: the equations, the hand-written BPTT (compiled kernels), and the numpy policy."""

from __future__ import annotations

import copy
import math
import pickle
import time

import numpy as np
import pytest
import torch

from pourcli.containers import Container, Material
from pourcli.learn import cell_kernels, peephole
from pourcli.learn.peephole import (
    PeepholeLSTMFunction,
    PouringNet,
    PouringNetFunction,
    active_columns,
    column_groups,
)
from pourcli.policy.base import Observation
from pourcli.policy.lstm import FEATURES, LSTMPolicy, Normalization, PeepholeWeights
from pourcli.task import PourTask


def _sig(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


def _net(seed: int = 0) -> PouringNet:
    torch.manual_seed(seed)
    net = PouringNet()
    with torch.no_grad():  # larger peepholes than the init, so a wrong peephole wiring shows
        for p in (net.cell.peep_i, net.cell.peep_f, net.cell.peep_o):
            p.uniform_(-1.5, 1.5)
    return net.eval()


def test_parameter_names_and_shapes() -> None:
    shapes = {k: tuple(v.shape) for k, v in PouringNet().state_dict().items()}
    assert shapes == {
        "cell.weight_ih": (64, 6),
        "cell.weight_hh": (64, 16),
        "cell.bias": (64,),
        "cell.peep_i": (16,),
        "cell.peep_f": (16,),
        "cell.peep_o": (16,),
        "head.weight": (1, 16),
        "head.bias": (1,),
    }


def _equations(sd: dict, x: np.ndarray, h: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One peephole-LSTM step written out as in the paper (ARCHITECTURE.md names, gate order i, f, g, o)."""
    Wi, Wf, Wg, Wo = np.split(sd["cell.weight_ih"], 4)
    Ri, Rf, Rg, Ro = np.split(sd["cell.weight_hh"], 4)
    bi, bf, bg, bo = np.split(sd["cell.bias"], 4)
    i = _sig(Wi @ x + Ri @ h + bi + sd["cell.peep_i"] * c)  # i and f see c(t-1)
    f = _sig(Wf @ x + Rf @ h + bf + sd["cell.peep_f"] * c)
    g = np.tanh(Wg @ x + Rg @ h + bg)
    c_new = f * c + i * g
    o = _sig(Wo @ x + Ro @ h + bo + sd["cell.peep_o"] * c_new)  # o sees c(t)
    return o * np.tanh(c_new), c_new


def test_steps_of_the_cell_match_the_equations_written_out() -> None:
    net = _net()
    sd = {k: v.double().numpy() for k, v in net.state_dict().items()}
    rng = np.random.default_rng(1)
    # The torch Function starts from zero state: its first three steps against the equations.
    xs = rng.normal(size=(3, 1, 6))
    h, c = np.zeros(16), np.zeros(16)
    expected = []
    for x in xs[:, 0]:
        h, c = _equations(sd, x, h, c)
        expected.append(h)
    with torch.no_grad():
        out = net.cell(torch.from_numpy(xs).float()).numpy()
    np.testing.assert_allclose(out[:, 0], np.stack(expected), atol=1e-5)
    assert np.abs(np.stack(expected)).max() > 0.01  # a real signal, not zeros matching zeros


def test_gradcheck_float64() -> None:
    torch.manual_seed(0)
    steps, batch, inputs, n = 6, 3, 6, 4
    x = torch.randn(steps, batch, inputs, dtype=torch.float64, requires_grad=True)
    params = [
        torch.randn(*s, dtype=torch.float64, requires_grad=True)
        for s in ((4 * n, inputs), (4 * n, n), (4 * n,), (n,), (n,), (n,))
    ]
    assert torch.autograd.gradcheck(PeepholeLSTMFunction.apply, (x, *params))


def test_gradcheck_float64_skipping_ended_sequences() -> None:
    torch.manual_seed(1)
    steps, batch, inputs, n = 7, 4, 6, 4
    x = torch.randn(steps, batch, inputs, dtype=torch.float64, requires_grad=True)
    params = [
        torch.randn(*s, dtype=torch.float64, requires_grad=True)
        for s in ((4 * n, inputs), (4 * n, n), (4 * n,), (n,), (n,), (n,))
    ]
    for need in ([4, 4, 4, 3, 3, 1, 1], [4, 4, 2, 2, 2, 2, 0], active_columns([3, 7, 2, 1], steps)):
        need = np.asarray(need, dtype=np.int64)
        assert torch.autograd.gradcheck(lambda *a, need=need: PeepholeLSTMFunction.apply(*a, need), (x, *params))


def test_active_columns_are_those_still_going() -> None:
    assert active_columns([7, 5, 3, 1], 7).tolist() == [4, 3, 3, 2, 2, 1, 1]
    assert active_columns([3, 7, 2, 1], 7).tolist() == [4, 3, 2, 2, 2, 2, 2]  # unsorted: up to the last running
    assert active_columns([4, 2], 6).tolist() == [2, 2, 1, 1, 0, 0] and active_columns([0, 0], 3).tolist() == [0] * 3
    assert active_columns([9], 5).tolist() == [1] * 5  # a length past the batch's steps


def test_skipping_the_padding_changes_neither_the_valid_outputs_nor_the_masked_gradient() -> None:
    net = _net(4).double()
    lengths = [40, 33, 20, 20, 5]
    x = torch.randn(40, 5, 6, dtype=torch.float64)
    valid = torch.arange(40)[:, None] < torch.tensor(lengths)[None]
    weights = torch.rand(40, 5, dtype=torch.float64) * valid
    outs, grads = [], []
    for given in (None, lengths):
        net.zero_grad()
        y = net(x, given)
        (weights * (y - 0.3) ** 2).sum().backward()
        outs.append(y.detach())
        grads.append({k: p.grad.clone() for k, p in net.named_parameters()})
    torch.testing.assert_close(outs[1][valid], outs[0][valid], rtol=0, atol=1e-12)
    assert torch.all(outs[1][~valid] == net.head.bias.detach())  # h = 0 where no step ran (a sorted batch)
    for k in grads[0]:
        torch.testing.assert_close(grads[1][k], grads[0][k], rtol=1e-10, atol=1e-12)


def _autograd_reference(x: torch.Tensor, cell: torch.nn.Module) -> torch.Tensor:
    """The same cell as a plain Python loop under autograd."""
    n = cell.hidden_size
    h = x.new_zeros(x.shape[1], n)
    c = x.new_zeros(x.shape[1], n)
    out = []
    for t in range(x.shape[0]):
        a = x[t] @ cell.weight_ih.t() + h @ cell.weight_hh.t() + cell.bias
        i = torch.sigmoid(a[:, :n] + cell.peep_i * c)
        f = torch.sigmoid(a[:, n : 2 * n] + cell.peep_f * c)
        g = torch.tanh(a[:, 2 * n : 3 * n])
        c = f * c + i * g
        o = torch.sigmoid(a[:, 3 * n :] + cell.peep_o * c)
        h = o * torch.tanh(c)
        out.append(h)
    return torch.stack(out)


def test_bptt_matches_autograd_on_a_padded_batch_loss() -> None:
    net = _net(2).double()
    x = torch.randn(40, 5, 6, dtype=torch.float64)
    weights = torch.rand(40, 5, dtype=torch.float64)
    grads = []
    for forward in (net.cell, lambda x: _autograd_reference(x, net.cell)):
        net.zero_grad()
        h = forward(x)
        loss = (weights * (net.head(h).squeeze(-1) - 0.3) ** 2).sum()
        loss.backward()
        grads.append({k: p.grad.clone() for k, p in net.named_parameters()})
    for k in grads[0]:
        torch.testing.assert_close(grads[0][k], grads[1][k], rtol=1e-9, atol=1e-12)


def test_kernels_match_autograd_to_1e_10_on_a_random_padded_batch() -> None:
    """Forward and every gradient of the compiled cell against the plain autograd loop, float64,
    a batch sorted longest first with most sequences ending early (the kernels skip their padding)."""
    net = _net(6).double()
    gen = torch.Generator().manual_seed(7)
    lengths = sorted(torch.randint(20, 121, (9,), generator=gen).tolist(), reverse=True)
    lengths[0] = 120
    valid = torch.arange(120)[:, None] < torch.tensor(lengths)[None]
    x = torch.randn(120, 9, 6, dtype=torch.float64, generator=gen) * valid[..., None]
    x.requires_grad_(True)
    weights = torch.rand(120, 9, dtype=torch.float64, generator=gen) * valid
    results = []
    for forward in (lambda x: net.cell(x, lengths), lambda x: _autograd_reference(x, net.cell)):
        net.zero_grad()
        x.grad = None
        h = forward(x)
        (weights * (net.head(h).squeeze(-1) - 0.3) ** 2).sum().backward()
        results.append((h.detach()[valid], x.grad.clone(), {k: p.grad.clone() for k, p in net.named_parameters()}))
    (h, gx, grads), (h_ref, gx_ref, grads_ref) = results
    assert h.abs().max() > 0.1 and all(g.abs().max() > 1e-4 for g in grads.values())  # real signals
    torch.testing.assert_close(h, h_ref, rtol=0, atol=1e-10)
    torch.testing.assert_close(gx[valid], gx_ref[valid], rtol=1e-10, atol=1e-12)
    for k in grads:
        torch.testing.assert_close(grads[k], grads_ref[k], rtol=1e-10, atol=1e-12)


def _splitmix_keep(seed: int, rows: int, n: int, p: float) -> np.ndarray:
    """The dropout mask (rows, n) as `cell_kernels.forward_head` documents it, written out in numpy."""
    with np.errstate(over="ignore"):
        z = np.uint64(seed) + (np.arange(rows * n, dtype=np.uint64) + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    bits = (z ^ (z >> np.uint64(31))) >> np.uint64(11)
    return (bits >= np.uint64(cell_kernels.keep_threshold(p))).reshape(rows, n)


def test_the_network_kernels_match_autograd_to_1e_10_with_their_dropout_mask() -> None:
    """y with and without dropout and every gradient (through both) of the fused network against the
    autograd loop, the head and the documented mask applied in torch; float64, padding skipped."""
    net = _net(10).double()
    gen = torch.Generator().manual_seed(11)
    lengths = [150, 140, 90, 90, 60, 33, 20]  # ~600 rows: the weight gradient's blocks of 128 rows
    steps, p, seed = 150, 0.3, 987654321
    valid = torch.arange(steps)[:, None] < torch.tensor(lengths)[None]
    x = (torch.randn(steps, 7, 6, dtype=torch.float64, generator=gen) * valid[..., None]).requires_grad_(True)
    w_kept, w_whole = (torch.rand(steps, 7, dtype=torch.float64, generator=gen) * valid for _ in range(2))
    need = active_columns(lengths, steps)
    rows = torch.from_numpy(np.repeat(np.arange(steps), need)), torch.from_numpy(
        np.concatenate([np.arange(k) for k in need]))
    mask = torch.zeros(steps, 7, 16, dtype=torch.float64)
    mask[rows] = torch.from_numpy(_splitmix_keep(seed, int(need.sum()), 16, p)).double() / (1 - p)
    assert 0.6 < float(mask[rows].bool().double().mean()) < 0.8  # ~1 - p kept

    def fused():
        cell = net.cell
        return PouringNetFunction.apply(x, cell.weight_ih, cell.weight_hh, cell.bias, cell.peep_i, cell.peep_f,
                                        cell.peep_o, net.head.weight, net.head.bias, need,
                                        cell_kernels.keep_threshold(p), seed)

    def reference():
        h = _autograd_reference(x, net.cell)
        return net.head(h * mask).squeeze(-1), net.head(h).squeeze(-1)

    results = []
    for forward in (fused, reference):
        net.zero_grad()
        x.grad = None
        y_kept, y_whole = forward()
        (w_kept * (y_kept - 0.3) ** 2 + w_whole * (y_whole + 0.2) ** 2).sum().backward()
        results.append((y_kept.detach()[valid], y_whole.detach()[valid], x.grad.clone(),
                        {k: q.grad.clone() for k, q in net.named_parameters()}))
    (*ys, gx, grads), (*ys_ref, gx_ref, grads_ref) = results
    for y, y_ref in zip(ys, ys_ref, strict=True):
        torch.testing.assert_close(y, y_ref, rtol=0, atol=1e-10)
    assert not torch.allclose(ys[0], ys[1])  # the mask did something
    torch.testing.assert_close(gx[valid], gx_ref[valid], rtol=1e-10, atol=1e-12)
    for k in grads:
        assert grads[k].abs().max() > 1e-4  # a real signal
        torch.testing.assert_close(grads[k], grads_ref[k], rtol=1e-10, atol=1e-12)


def _network_inputs(steps: int, batch: int, n: int, inputs: int = 6) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Random float64 x and parameters of `PouringNetFunction` (cell, peepholes, head), for gradchecks."""
    x = torch.randn(steps, batch, inputs, dtype=torch.float64, requires_grad=True)
    params = [
        torch.randn(*s, dtype=torch.float64, requires_grad=True)
        for s in ((4 * n, inputs), (4 * n, n), (4 * n,), (n,), (n,), (n,), (1, n), (1,))
    ]
    return x, params


def test_gradcheck_of_the_network_function_float64() -> None:
    torch.manual_seed(3)
    x, params = _network_inputs(steps=7, batch=4, n=4)
    for need in (None, np.asarray([4, 4, 3, 3, 1, 1, 0], dtype=np.int64)):
        assert torch.autograd.gradcheck(
            lambda *a, need=need: PouringNetFunction.apply(*a, need, cell_kernels.keep_threshold(0.5), 42),
            (x, *params))


def _network_pass(net: PouringNet, x: torch.Tensor, need: np.ndarray, seed: int) -> tuple[torch.Tensor, ...]:
    """y with and without dropout (p = 0.5), then the gradients of x and of every parameter of a loss on both."""
    net.zero_grad()
    x = x.detach().clone().requires_grad_(True)
    cell = net.cell
    y_kept, y_whole = PouringNetFunction.apply(x, cell.weight_ih, cell.weight_hh, cell.bias, cell.peep_i, cell.peep_f,
                                               cell.peep_o, net.head.weight, net.head.bias, need,
                                               cell_kernels.keep_threshold(0.5), seed)
    ((y_kept - 0.3) ** 2 + (y_whole + 0.2) ** 2).sum().backward()
    return y_kept.detach(), y_whole.detach(), x.grad, *(q.grad.clone() for q in net.parameters())


def test_column_groups_split_a_large_pass_into_even_and_odd_columns() -> None:
    need = active_columns([300, 300, 200, 120, 119, 40, 3], 300)
    assert column_groups(need, 7) == [(slice(None), need)]  # 1082 rows: too few to be worth a thread
    rows = int(need.sum())
    big = active_columns([4000, 3000, 2000, 10, 9], 4000)
    (even, even_need), (odd, odd_need) = column_groups(big, 5)
    assert (even, odd) == (slice(0, None, 2), slice(1, None, 2))
    assert even_need.sum() == 4000 + 2000 + 9 and odd_need.sum() == 3000 + 10  # columns 0, 2, 4 and 1, 3
    assert rows < peephole.SPLIT_MIN_ROWS <= big.sum()


def test_a_pass_split_in_two_is_the_two_column_groups_as_passes_of_their_own(monkeypatch) -> None:
    """Group k's mask comes from seed + k; y and x's gradient are the groups' columns, the parameters'
    gradients the groups' sums."""
    net = _net(13).double().train()
    lengths = [90, 90, 70, 41, 40, 12, 5]
    x = torch.randn(90, 7, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    need, seed = active_columns(lengths, 90), 2**62 - 7
    monkeypatch.setattr(peephole, "SPLIT_MIN_ROWS", 0)
    split = _network_pass(net, x, need, seed)
    monkeypatch.setattr(peephole, "SPLIT_MIN_ROWS", 10**12)
    even = _network_pass(net, x[:, 0::2], active_columns(lengths[0::2], 90), seed)
    odd = _network_pass(net, x[:, 1::2], active_columns(lengths[1::2], 90), seed + 1)
    for got, (a, b) in zip(split[:3], zip(even[:3], odd[:3], strict=True), strict=True):
        torch.testing.assert_close(got[:, 0::2], a, rtol=0, atol=0)
        torch.testing.assert_close(got[:, 1::2], b, rtol=0, atol=0)
    for got, a, b in zip(split[3:], even[3:], odd[3:], strict=True):
        assert a.abs().max() > 1e-4
        torch.testing.assert_close(got, a + b, rtol=1e-12, atol=1e-12)
    whole = _network_pass(net, x, need, seed)
    assert not torch.equal(whole[0], split[0])  # one group: one mask stream, the batch's own
    torch.testing.assert_close(whole[1], split[1], rtol=1e-12, atol=1e-14)  # without dropout: round-off apart


def test_a_single_core_runs_the_groups_one_after_the_other_to_the_same_result(monkeypatch) -> None:
    net = _net(14).train()
    x = torch.randn(60, 5, 6, generator=torch.Generator().manual_seed(3))
    need = active_columns([60, 50, 50, 20, 1], 60)
    monkeypatch.setattr(peephole, "SPLIT_MIN_ROWS", 0)
    two = _network_pass(net, x, need, 77)
    monkeypatch.setattr(peephole, "cores", lambda: 1)
    one = _network_pass(net, x, need, 77)
    for a, b in zip(two, one, strict=True):
        assert torch.equal(a, b)


def test_gradcheck_of_the_network_function_split_in_two(monkeypatch) -> None:
    monkeypatch.setattr(peephole, "SPLIT_MIN_ROWS", 0)
    torch.manual_seed(4)
    x, params = _network_inputs(steps=6, batch=5, n=3)
    need = np.asarray([5, 5, 4, 2, 1, 1], dtype=np.int64)
    assert len(column_groups(need, 5)) == 2
    assert torch.autograd.gradcheck(
        lambda *a: PouringNetFunction.apply(*a, need, cell_kernels.keep_threshold(0.5), 42), (x, *params))


def test_an_error_in_a_groups_thread_reaches_the_caller() -> None:
    ran = []

    def run(k: int) -> None:
        ran.append(k)
        if k == 1:
            raise ValueError("group 1 failed")

    with pytest.raises(ValueError, match="group 1 failed"):
        peephole._side_by_side(run, 2)
    assert sorted(ran) == [0, 1]  # the first group still ran, and was waited for


def test_a_ctrl_c_in_the_callers_group_returns_once_the_other_group_has_ended(monkeypatch) -> None:
    monkeypatch.setattr(peephole, "cores", lambda: 2)
    ended = []

    def run(k: int) -> None:
        if k == 0:
            raise KeyboardInterrupt
        time.sleep(0.2)
        ended.append(k)

    with pytest.raises(KeyboardInterrupt):
        peephole._side_by_side(run, 2)
    assert ended == [1]  # no group is left running into a pass that is being torn down


def test_the_dropout_mask_is_drawn_anew_from_torchs_generator() -> None:
    net = _net(12).train()
    x = torch.randn(30, 3, 6)
    torch.manual_seed(5)
    first, second = net.forward_pair(x)[0], net.forward_pair(x)[0]
    torch.manual_seed(5)
    assert torch.equal(net.forward_pair(x)[0], first) and not torch.equal(first, second)
    assert torch.equal(net.forward_pair(x)[1], net.eval()(x))  # the second output: no dropout


def test_a_float32_batch_is_computed_in_float64_and_returned_in_float32() -> None:
    net = _net(8)
    x = torch.randn(300, 3, 6)
    y32 = net.cell(x, [300, 200, 50])
    y64 = net.double().cell(x.double(), [300, 200, 50])
    assert y32.dtype == torch.float32
    # only the float32 rounding of inputs, weights and outputs: no float32 drift over 300 steps
    torch.testing.assert_close(y32.double(), y64, rtol=0, atol=2e-7)


def test_a_nan_propagates_through_the_kernels() -> None:
    """Training stops on a NaN loss (`TrainingDiverged`): the clamped exp must not swallow one."""
    net = _net(9).double()
    x = torch.randn(50, 8, 6, dtype=torch.float64)
    x[10, 3, 0] = math.nan
    h = net.cell(x)
    assert torch.isnan(h[10:, 3]).all() and not torch.isnan(h[:10]).any() and not torch.isnan(h[:, 4]).any()


def test_the_kernels_sigmoid_and_tanh_are_within_a_few_ulp() -> None:
    z = np.concatenate((np.linspace(-40, 40, 4001), np.geomspace(1e-300, 1e-3, 300), -np.geomspace(1e-300, 1e-3, 300),
                        [0.0, -0.0, 700.0, -700.0, 1e4, -1e4]))
    sig = np.array([cell_kernels._sigmoid(v) for v in z])
    tanh = np.array([cell_kernels._tanh(v) for v in z])
    with np.errstate(over="ignore"):
        want_sig = 1.0 / (1.0 + np.exp(-z))
    ulp = np.finfo(np.float64).eps
    assert np.all(np.abs(sig - want_sig) <= 4 * ulp * want_sig + 1e-300)  # the argument is clamped to +-700
    assert np.all(np.abs(tanh - np.tanh(z)) <= 4 * ulp * np.abs(np.tanh(z)))  # relative, also near 0
    assert np.array_equal(np.sign(tanh), np.sign(z))


def test_dropout_only_in_training() -> None:
    net = _net()
    x = torch.randn(10, 4, 6)
    with torch.no_grad():
        assert torch.equal(net.eval()(x), net(x))
        assert not torch.allclose(net.train()(x), net.eval()(x))


def _task(target_g: float = 150.0) -> PourTask:
    cup = Container(id="cup", name="cup", H_mm=120.0, D_mm=80.0, profile_mm=((0.0, 40.0), (120.0, 40.0)))
    return PourTask(cup, Material(id="water", name="water", kind="liquid", density_g_per_ml=1.0), 400.0, target_g)


def test_numpy_policy_matches_the_torch_network_open_loop() -> None:
    net = _net(3)
    norm = Normalization(
        mean=(30.0, 50.0, 400.0, 150.0, 110.0, 0.025), std=(20.0, 60.0, 80.0, 60.0, 20.0, 0.004), y_mean=2.0, y_std=15.0
    )
    policy = LSTMPolicy(PeepholeWeights.from_state_dict(net.state_dict()), norm, "T")
    task = _task()
    rng = np.random.default_rng(0)
    theta, f = np.cumsum(rng.uniform(0, 1, 50)), np.cumsum(rng.uniform(0, 2, 50))
    policy.reset(task)
    got = [policy.step(Observation(k / 60, a, w)) for k, (a, w) in enumerate(zip(theta, f, strict=True))]
    x = np.column_stack([theta, f, np.tile(task.static_features, (50, 1))])
    xn = (x - np.array(norm.mean)) / np.array(norm.std)
    with torch.no_grad():
        want = net(torch.from_numpy(xn[:, None, :]).float())[:, 0].numpy() * norm.y_std + norm.y_mean
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert policy.name == "lstm" and policy.model_id == "T"
    policy.reset(task)  # reset clears the recurrent state
    assert policy.step(Observation(0.0, theta[0], f[0])) == pytest.approx(got[0])


def test_a_copied_or_pickled_policy_steps_on_alike_and_apart() -> None:
    """The step works in buffers and views of them: a copy must carry the state, not share the buffers."""
    policy = LSTMPolicy(PeepholeWeights.from_state_dict(_net(2).state_dict()), Normalization((0.0,) * 6, (1.0,) * 6),
                        "T")
    task = _task()
    obs = [Observation(k / 60, 1.5 * k, 2.0 * k) for k in range(40)]
    policy.reset(task)
    for o in obs[:20]:
        policy.step(o)
    copies = [copy.copy(policy), copy.deepcopy(policy), pickle.loads(pickle.dumps(policy))]
    want = [policy.step(o) for o in obs[20:]]
    for other in copies:  # the original stepped on meanwhile: a shared buffer would show here
        assert [other.step(o) for o in obs[20:]] == want


def test_policy_rejects_a_nan_target() -> None:
    policy = LSTMPolicy(
        PeepholeWeights.from_state_dict(_net().state_dict()), Normalization((0.0,) * 6, (1.0,) * 6), "T"
    )
    with pytest.raises(ValueError, match="finite"):
        policy.reset(_task(math.nan))


def test_features_order() -> None:
    assert FEATURES == ("theta_deg", "f_g", "f_total_g", "f_2pour_g", "H_mm", "kappa_per_mm")


def _run(policy: LSTMPolicy, task: PourTask, steps: int = 30) -> list[float]:
    policy.reset(task)
    return [policy.step(Observation(k / 60, 1.5 * k, 2.0 * k)) for k in range(steps)]


def test_policy_holds_the_container_to_the_trained_ranges_but_not_the_target() -> None:
    weights, norm = PeepholeWeights.from_state_dict(_net(5).state_dict()), Normalization((0.0,) * 6, (1.0,) * 6)
    ranges = {"f_total_g": [100.0, 300.0], "f_2pour_g": [20.0, 200.0], "H_mm": [90.0, 180.0],
              "kappa_per_mm": [0.02, 0.03]}
    held, free = LSTMPolicy(weights, norm, "T", static_ranges=ranges), LSTMPolicy(weights, norm, "T")
    water = _task().material
    # 400 g in a bottle 300 mm tall and 50 wide: past every held range; the edge is the nearest inside
    tall = PourTask(Container(id="tall", name="tall", H_mm=300.0, D_mm=50.0, profile_mm=((0.0, 25.0), (300.0, 25.0))),
                    water, 400.0, 150.0)
    edge_cup = Container(id="edge", name="edge", H_mm=180.0, D_mm=2 / 0.03, profile_mm=((0.0, 33.3), (180.0, 33.3)))
    edge = PourTask(edge_cup,
                    water, 300.0, 150.0)
    assert _run(held, tall) == pytest.approx(_run(free, edge))  # the tall one poured as the nearest known
    assert _run(held, tall) != pytest.approx(_run(free, tall))
    far_target = PourTask(edge.container, edge.material, 300.0, 290.0)  # past the trained 200 g: kept
    assert _run(held, far_target) == pytest.approx(_run(free, far_target))
