"""The step loops of the peephole LSTM's training pass, compiled with numba (float64 throughout).

Each step of a 16-unit cell is ~1-2 us of arithmetic; issued as ~20 numpy/torch calls it cost
~100-330 us. Here a step is one pass of compiled code: a BLAS product and a few loops.

Layout: the computed (step, column) pairs are packed in step order, step t's need[t] columns at
rows off[t] .. off[t] + need[t] (`need` non-increasing: the sequences still going in a batch
sorted longest first), so no padding is computed. A row's gates go unit by unit (i, f, g, o of
unit 0, then unit 1, ...), so a step's pre-activations are one BLAS product (n, H + I + 1) x
(H + I + 1, 4H) of its [h(t-1), x(t), 1] rows, bias folded in, written where the activations go;
its loops run flat over the step's n x H (column, unit) entries (the gates 4 apart) and vectorize,
and BPTT's d loss / d pre-activations of a step are the rows its products read as they are.

Two ends: `forward`/`backward` give and take h (T, B, H), the cell alone; `forward_head`/
`backward_head` put dropout and the linear head (H -> 1) on h inside the step loop and give and
take the network's outputs y (T, B), with and without dropout, so h never leaves the kernels. The
dropout mask is SplitMix64's stream from a seed, a number per (row, unit), drawn where it is used
and kept for BPTT: ~2 ms a wine-batch epoch, where torch.rand_like over (T, H, B) took ~9.

The weight gradient, the sum over rows of [h(t-1), x(t), 1]^T da, is taken a block of rows at a
time as BPTT produces da (one BLAS product while the block is in cache), so da is never stored
whole.

sigmoid and tanh go through `_exp_parts`, a branch-free exp that vectorizes (libm's exp does
not, and numba's scalar tanh is ~50 ns): within 1.5 ulp; the tanh, written with an expm1, is
within a few ulp even near 0. A fast approximate tanh (3e-7) was tried first and made a model's
outputs drift by up to 5e-2 at a sensitive step, hence full precision.

`cache=True`: the compile (seconds) happens once per install, in `__pycache__` beside this file
or, where that is not writable, in numba's user cache directory (`NUMBA_CACHE_DIR` overrides both).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# error_model="numpy": no divide-by-zero check, which would keep the loops scalar; "contract": FMAs.
_JIT = {"cache": True, "error_model": "numpy", "fastmath": {"contract"}, "nogil": True}

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split so that k * _LN2_HI is exact for |k| < 2^20
_LN2_LO = 1.90821492927058770002e-10
# Adding 1.5 * 2^52 rounds to an integer k in the low bits of the mantissa, read off as k + the shifter's bits.
_SHIFTER = 6755399441055744.0
_SHIFTER_BITS = np.int64(np.float64(_SHIFTER).view(np.int64))
# (e^r - 1) / r on |r| <= ln(2) / 2 to 1.8e-17: a Chebyshev fit of degree 10 (13 Taylor terms did it before;
# together with the shifter's rounding, which replaced a floor and two conversions, sigmoid and tanh cost 23 % less)
_C = (1.0, 0.5000000000000006, 0.1666666666666667, 0.04166666666657314, 0.008333333333326141,
      0.0013888888932488599, 0.00019841269874800493, 2.4801504346997686e-05, 2.7557255425746435e-06,
      2.7626357241447223e-07, 2.510520637395701e-08)

# SplitMix64 (Steele, Lea & Flood 2014): the k-th number of the stream seeded s is _mix(s + k * gamma)
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
# Rows per block of the weight gradient (da of the block's rows x their hz, one BLAS product while both
# are in cache). Small enough that OpenBLAS keeps the product on this thread (23 x 64 x 128 is below its
# m n k < 2^18 threshold): handed to its second thread on a busy 2-core machine, it took ~10x longer.
_BLOCK_ROWS = 128


@njit(inline="always", **_JIT)
def _exp_parts(x: float) -> tuple[float, float]:
    """(2^k, q) with exp(x) = 2^k (1 + q): Cody-Waite reduction and a polynomial, no branches."""
    x = min(max(x, -700.0), 700.0)
    shifted = x * _LOG2E + _SHIFTER
    k = shifted - _SHIFTER
    r = (x - k * _LN2_HI) - k * _LN2_LO
    # Estrin's scheme: 4 dependent FMAs instead of Horner's 10 (the loops were latency-bound)
    r2 = r * r
    r4 = r2 * r2
    p03 = (_C[0] + _C[1] * r) + (_C[2] + _C[3] * r) * r2
    p47 = (_C[4] + _C[5] * r) + (_C[6] + _C[7] * r) * r2
    p8a = (_C[8] + _C[9] * r) + _C[10] * r2
    p = p03 + (p47 + p8a * r4) * r4
    scale = np.int64((np.float64(shifted).view(np.int64) - _SHIFTER_BITS + 1023) << 52).view(np.float64)  # 2^k
    return scale, p * r


@njit(inline="always", **_JIT)
def _sigmoid(x: float) -> float:
    scale, q = _exp_parts(-x)
    return 1.0 / (scale * q + scale + 1.0)  # 1 + e^-x


@njit(inline="always", **_JIT)
def _tanh(x: float) -> float:
    # tanh|x| = -m / (2 + m), m = expm1(-2|x|) = 2^k q + (2^k - 1): no cancellation where k = 0
    scale, q = _exp_parts(-2.0 * abs(x))
    m = scale * q + (scale - 1.0)
    return math.copysign(-m / (2.0 + m), x)


@njit(inline="always", **_JIT)
def _uniform_bits(seed: np.uint64, k: int) -> np.uint64:
    """The k-th number (k >= 0) of the SplitMix64 stream seeded `seed`, top 53 bits: uniform in [0, 2^53)."""
    z = seed + np.uint64(k + 1) * _GAMMA
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return (z ^ (z >> np.uint64(31))) >> np.uint64(11)


def keep_threshold(p: float) -> int:
    """The mask keeps a unit where its 53 uniform bits are >= this: with probability 1 - p (p * 2^53 rounded up)."""
    return math.ceil(p * 2.0**53)


@njit(inline="always", **_JIT)
def _tiled(p: np.ndarray, width: int) -> np.ndarray:
    """p (k, H) repeated for `width` columns: (k, width * H), a step's (column, unit) entries, flat."""
    out = np.empty((p.shape[0], width * p.shape[1]))
    for j in range(width):
        out[:, j * p.shape[1] : (j + 1) * p.shape[1]] = p
    return out


@njit(inline="always", **_JIT)
def _step(t: int, x: np.ndarray, hz: np.ndarray, act: np.ndarray, c: np.ndarray, tanh_c: np.ndarray,
          w_gates: np.ndarray, peeps: np.ndarray, need: np.ndarray, off: np.ndarray, h: np.ndarray,
          zero: np.ndarray) -> None:
    """Step t of the recurrence on its need[t] rows: act, c and tanh_c, h(t) flat into h (width H) and into
    the h(t-1) part of step t + 1's hz rows. peeps (3, width H) tiled; zero (width H,): c(-1)."""
    n_h, n_in = c.shape[1], x.shape[2]
    n, row = need[t], off[t]
    size = n * n_h
    for j in range(n):
        if t == 0:
            hz[row + j, :n_h] = 0.0  # h(-1)
        hz[row + j, n_h : n_h + n_in] = x[t, j]
        hz[row + j, n_h + n_in] = 1.0
    np.dot(hz[row : row + n], w_gates, act[row : row + n])  # the pre-activations, activated in place
    a = act[row : row + n].reshape(-1)
    c_prev = c[off[t - 1] : off[t - 1] + n].reshape(-1) if t > 0 else zero[:size]
    c_new, th_new = c[row : row + n].reshape(-1), tanh_c[row : row + n].reshape(-1)
    p_i, p_f, p_o = peeps[0, :size], peeps[1, :size], peeps[2, :size]
    for e in range(size):  # i and f see c(t-1), o sees c(t)
        i = _sigmoid(a[4 * e] + p_i[e] * c_prev[e])
        f = _sigmoid(a[4 * e + 1] + p_f[e] * c_prev[e])
        g = _tanh(a[4 * e + 2])
        cc = f * c_prev[e] + i * g
        o = _sigmoid(a[4 * e + 3] + p_o[e] * cc)
        th = _tanh(cc)
        a[4 * e], a[4 * e + 1], a[4 * e + 2], a[4 * e + 3] = i, f, g, o
        c_new[e], th_new[e], h[e] = cc, th, o * th
    if t + 1 < need.size:
        nxt = off[t + 1]
        for j in range(need[t + 1]):
            hz[nxt + j, :n_h] = h[j * n_h : (j + 1) * n_h]


@njit(**_JIT)
def forward(
    x: np.ndarray, out: np.ndarray, hz: np.ndarray, act: np.ndarray, c: np.ndarray, tanh_c: np.ndarray,
    w_gates: np.ndarray, peeps: np.ndarray, need: np.ndarray, off: np.ndarray,
) -> None:
    """The forward recurrence: x (T, B, I) in, h into out (T, B, H) (zeroed by the caller), and per
    row: hz (N, H + I + 1) = [h(t-1), x(t), 1]; act (N, 4H) the gate activations, unit by unit
    (i, f, g, o of unit 0, then of unit 1, ...); c (N, H) c(t); tanh_c (N, H) tanh(c(t)).

    w_gates (H + I + 1, 4H) = [weight_hh | weight_ih | bias]^T with its columns in act's order, so a
    step's pre-activations but the peepholes' terms are one product; peeps (3, H): i, f, o.
    """
    width, n_h = (need[0] if need.size else 0), c.shape[1]
    h, zero, tiles = np.empty(width * n_h), np.zeros(width * n_h), _tiled(peeps, width)
    for t in range(need.size):
        n = need[t]
        if n == 0:
            break
        _step(t, x, hz, act, c, tanh_c, w_gates, tiles, need, off, h, zero)
        out[t, :n] = h[: n * n_h].reshape((n, n_h))


@njit(**_JIT)
def forward_head(
    x: np.ndarray, y: np.ndarray, keep: np.ndarray, hz: np.ndarray, act: np.ndarray, c: np.ndarray,
    tanh_c: np.ndarray, w_gates: np.ndarray, peeps: np.ndarray, head: np.ndarray, threshold: int, seed: int,
    need: np.ndarray, off: np.ndarray,
) -> None:
    """`forward` with dropout and the linear head on h, h itself not kept: y (2, T, B) (the bias, set by
    the caller, where no step ran) gets y(t) with dropout in y[0] and without in y[1]; keep (N, H) the
    mask, 1 kept, 0 dropped.

    head (H + 1) = [weight, bias]; a unit is kept where its number of the stream `seed` (the
    row's, unit by unit) is >= `threshold` (`keep_threshold`), and then scaled by 1 / (1 - p).
    """
    width, n_h = (need[0] if need.size else 0), c.shape[1]
    h, zero, tiles = np.empty(width * n_h), np.zeros(width * n_h), _tiled(peeps, width)
    w, bias = head[:n_h], head[n_h]
    threshold_u, seed_u = np.uint64(threshold), np.uint64(seed)
    scale = 2.0**53 / (2.0**53 - threshold)  # 1 / (1 - p) for the p the threshold stands for
    keep_flat = keep.reshape(-1)
    for t in range(need.size):
        n, row = need[t], off[t]
        if n == 0:
            break
        _step(t, x, hz, act, c, tanh_c, w_gates, tiles, need, off, h, zero)
        for e in range(row * n_h, (row + n) * n_h):  # flat over the step's (column, unit): vectorizes
            keep_flat[e] = _uniform_bits(seed_u, e) >= threshold_u
        for j in range(n):
            m = keep[row + j]
            kept, whole = 0.0, 0.0
            for u in range(n_h):
                wh = w[u] * h[j * n_h + u]
                whole += wh
                kept += wh * m[u]
            y[0, t, j] = bias + scale * kept
            y[1, t, j] = bias + whole


@njit(inline="always", **_JIT)
def _unit_bptt(dh: float, i: float, f: float, g: float, o: float, th: float, c_prev: float, carry: float,
               p_i: float, p_f: float, p_o: float) -> tuple[float, float, float, float, float]:
    """One (row, unit) of BPTT: d loss / d the pre-activations i, f, g, o, and the carry to step t - 1
    (d loss / d c(t-1) through this step's f and the i, f peepholes), given dh = d loss / d h(t) and
    carry = d loss / d c(t) through step t + 1."""
    dao = dh * th * o * (1.0 - o)
    dc = dh * o * (1.0 - th * th) + dao * p_o + carry
    dai = dc * g * i * (1.0 - i)
    daf = dc * c_prev * f * (1.0 - f)
    return dai, daf, dc * i * (1.0 - g * g), dao, dc * f + dai * p_i + daf * p_f


@njit(inline="always", **_JIT)
def _bptt_rows(size: int, dh: np.ndarray, a: np.ndarray, th: np.ndarray, c_prev: np.ndarray, c_now: np.ndarray,
               carry: np.ndarray, tiles: np.ndarray, sums: np.ndarray, gates: np.ndarray, d: np.ndarray) -> None:
    """BPTT through a step's `size` (column, unit) entries, flat: dh d loss / d h(t) in; d (the da rows, unit
    by unit), carry and the peepholes' sums out; gates (4, width H) scratch.

    Three loops, not one: in one, its ~15 arrays needed more runtime alias checks than LLVM makes,
    and it stayed scalar (a third of the backward's time).
    """
    d_i, d_f, d_g, d_o = gates[0], gates[1], gates[2], gates[3]
    p_i, p_f, p_o, s_i, s_f, s_o = tiles[0], tiles[1], tiles[2], sums[0], sums[1], sums[2]
    for e in range(size):
        d_i[e], d_f[e], d_g[e], d_o[e], carry[e] = _unit_bptt(dh[e], a[4 * e], a[4 * e + 1], a[4 * e + 2], a[4 * e + 3],
                                                              th[e], c_prev[e], carry[e], p_i[e], p_f[e], p_o[e])
    for e in range(size):
        s_i[e] += d_i[e] * c_prev[e]
        s_f[e] += d_f[e] * c_prev[e]
        s_o[e] += d_o[e] * c_now[e]
    for e in range(size):
        d[4 * e], d[4 * e + 1], d[4 * e + 2], d[4 * e + 3] = d_i[e], d_f[e], d_g[e], d_o[e]


@njit(inline="always", **_JIT)
def _flush(grad_w: np.ndarray, hz: np.ndarray, da_block: np.ndarray, lo: int, hi: int, part: np.ndarray) -> None:
    """grad_w += hz[lo:hi]^T da[lo:hi], da's rows the block's last."""
    if hi > lo:
        np.dot(hz[lo:hi].T, da_block[da_block.shape[0] - (hi - lo) :], part)
        grad_w += part


@njit(inline="always", **_JIT)
def _enter_step(t: int, lo: int, hi: int, dh_next: np.ndarray, da_block: np.ndarray, grad_w: np.ndarray,
                part: np.ndarray, hz: np.ndarray, w_hh: np.ndarray, need: np.ndarray, off: np.ndarray,
                ) -> tuple[int, int, int]:
    """BPTT's bookkeeping before step t: dh_next (flat) = da(t + 1) weight_hh on the columns step t + 1
    ran, 0 on the others; the block of da rows (rows lo .. hi, the block's last) flushed into grad_w if
    step t's do not fit below them. Returns the block's new lo, hi and the index of step t's first row."""
    n_h, rows = w_hh.shape[1], da_block.shape[0]
    n, row = need[t], off[t]
    n_next = need[t + 1] if t + 1 < need.size else 0
    if n_next > 0:  # one product
        start = rows - (hi - lo)
        np.dot(da_block[start : start + n_next], w_hh, dh_next[: n_next * n_h].reshape((n_next, n_h)))
    dh_next[n_next * n_h : n * n_h] = 0.0
    if hi - row > rows:
        _flush(grad_w, hz, da_block, lo, hi, part)
        hi = lo
    return row, hi, rows - (hi - row)


@njit(inline="always", **_JIT)
def _scratch(width: int, n_h: int, n_z: int) -> tuple[np.ndarray, ...]:
    """BPTT's working arrays: dh_next (width H); the block of da rows (rows, 4H); carry (width H),
    d loss / d c(t) through step t + 1; sums (4, width H) of the peepholes' (and the head's) gradients
    per (column, unit); part (H + I + 1, 4H); zero (width H); gates (4, width H) and dh (width H)."""
    return (np.empty(width * n_h), np.empty((max(width, _BLOCK_ROWS), 4 * n_h)), np.zeros(width * n_h),
            np.zeros((4, width * n_h)), np.empty((n_z, 4 * n_h)), np.zeros(width * n_h), np.empty((4, width * n_h)),
            np.empty(width * n_h))


@njit(inline="always", **_JIT)
def _finish(grad_w: np.ndarray, grad_peep: np.ndarray, hz: np.ndarray, da_block: np.ndarray, lo: int, hi: int,
            part: np.ndarray, sums: np.ndarray) -> None:
    _flush(grad_w, hz, da_block, lo, hi, part)
    n_h = grad_peep.shape[1]
    for j in range(sums.shape[1] // n_h):
        grad_peep += sums[:3, j * n_h : (j + 1) * n_h]


@njit(**_JIT)
def backward(
    grad_w: np.ndarray, grad_peep: np.ndarray, grad_x: np.ndarray, grad_out: np.ndarray, hz: np.ndarray,
    act: np.ndarray, c: np.ndarray, tanh_c: np.ndarray, w_gates: np.ndarray, peeps: np.ndarray,
    need: np.ndarray, off: np.ndarray,
) -> None:
    """BPTT from grad_out (T, B, H), d loss / d h: grad_w (H + I + 1, 4H) the gradient of w_gates,
    grad_peep (3, H) the peepholes'; and, unless it is empty, grad_x (T, B, I). All zeroed by the caller."""
    width, n_h = (need[0] if need.size else 0), c.shape[1]
    dh_next, da_block, carry, sums, part, zero, gates, dh = _scratch(width, n_h, hz.shape[1])
    w_hh, w_x = np.ascontiguousarray(w_gates[:n_h].T), np.ascontiguousarray(w_gates[n_h:-1].T)
    tiles = _tiled(peeps, width)
    lo = hi = hz.shape[0]
    for t in range(need.size - 1, -1, -1):
        n, row = need[t], off[t]
        if n == 0:
            continue
        lo, hi, base = _enter_step(t, lo, hi, dh_next, da_block, grad_w, part, hz, w_hh, need, off)
        size = n * n_h
        a, d = act[row : row + n].reshape(-1), da_block[base : base + n].reshape(-1)
        c_prev = c[off[t - 1] : off[t - 1] + n].reshape(-1) if t > 0 else zero[:size]
        g_out = grad_out[t, :n].reshape(-1)
        for e in range(size):
            dh[e] = g_out[e] + dh_next[e]
        _bptt_rows(size, dh, a, tanh_c[row : row + n].reshape(-1), c_prev, c[row : row + n].reshape(-1), carry, tiles,
                   sums, gates, d)
        if grad_x.size:
            np.dot(da_block[base : base + n], w_x, grad_x[t, :n])
    _finish(grad_w, grad_peep, hz, da_block, lo, hi, part, sums)


@njit(**_JIT)
def backward_head(
    grad_w: np.ndarray, grad_peep: np.ndarray, grad_head: np.ndarray, grad_x: np.ndarray, grad_y: np.ndarray,
    keep: np.ndarray, hz: np.ndarray, act: np.ndarray, c: np.ndarray, tanh_c: np.ndarray, w_gates: np.ndarray,
    peeps: np.ndarray, head: np.ndarray, threshold: int, need: np.ndarray, off: np.ndarray,
) -> None:
    """`backward` from grad_y (2, T, B), d loss / d y of `forward_head`'s two outputs: also grad_head
    (H + 1) the head's weight and bias gradients (the bias's over every (step, column), run or not).
    All zeroed by the caller."""
    width, n_h = (need[0] if need.size else 0), c.shape[1]
    dh_next, da_block, carry, sums, part, zero, gates, dh = _scratch(width, n_h, hz.shape[1])
    w_hh, w_x = np.ascontiguousarray(w_gates[:n_h].T), np.ascontiguousarray(w_gates[n_h:-1].T)
    tiles, w = _tiled(peeps, width), _tiled(head[:n_h].reshape((1, n_h)), width)[0]
    scale = 2.0**53 / (2.0**53 - threshold)
    g_kept, g_whole = np.empty(width * n_h), np.empty(width * n_h)  # the step's d loss / d y, per (column, unit)
    keep_flat = keep.reshape(-1)
    lo = hi = hz.shape[0]
    for t in range(need.size - 1, -1, -1):
        n, row = need[t], off[t]
        if n == 0:
            continue
        lo, hi, base = _enter_step(t, lo, hi, dh_next, da_block, grad_w, part, hz, w_hh, need, off)
        size = n * n_h
        for j in range(n):
            g_kept[j * n_h : (j + 1) * n_h] = scale * grad_y[0, t, j]
            g_whole[j * n_h : (j + 1) * n_h] = grad_y[1, t, j]
        a, d = act[row : row + n].reshape(-1), da_block[base : base + n].reshape(-1)
        c_prev = c[off[t - 1] : off[t - 1] + n].reshape(-1) if t > 0 else zero[:size]
        th, m, s_w = tanh_c[row : row + n].reshape(-1), keep_flat[row * n_h :], sums[3]
        for e in range(size):  # y = bias + w . (h mask scale), and without the mask
            g = g_kept[e] * m[e] + g_whole[e]
            s_w[e] += a[4 * e + 3] * th[e] * g
            dh[e] = w[e] * g + dh_next[e]
        _bptt_rows(size, dh, a, th, c_prev, c[row : row + n].reshape(-1), carry, tiles, sums, gates, d)
        if grad_x.size:
            np.dot(da_block[base : base + n], w_x, grad_x[t, :n])
    _finish(grad_w, grad_peep, hz, da_block, lo, hi, part, sums)
    for j in range(width):
        grad_head[:n_h] += sums[3, j * n_h : (j + 1) * n_h]
    grad_head[n_h] = grad_y.sum()
