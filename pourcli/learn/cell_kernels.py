"""The step loops of the peephole LSTM's training pass, compiled with numba (float64 throughout).

Each step of a 16-unit cell is ~1-2 us of arithmetic; issued as ~20 numpy/torch calls it cost
~100-330 us. Here a step is one pass of compiled code: a BLAS product and a few loops.

Layout: the computed (step, column) pairs are packed in step order, step t's need[t] columns at
rows off[t] .. off[t] + need[t] (`need` non-increasing: the sequences still going in a batch
sorted longest first), so no padding is computed. A step's rows are contiguous: its
pre-activations are one BLAS product (n, H + I + 1) x (H + I + 1, 4H), bias folded in, and the
gates are stored gate-major (4, N, H), so the gate loop runs flat over the step's n x H (column,
unit) entries and vectorizes (loops over 16 units or a step's few columns are too short: their
scalar remainders cost ~20 ns an exp). The packing also makes the weight gradient one matmul
over exactly the computed pairs (the caller's, in torch).

sigmoid and tanh go through `_exp_parts`, a branch-free exp that vectorizes (libm's exp does
not, and numba's scalar tanh is ~50 ns): 1 ulp; the tanh, written with an expm1, is within a few
ulp even near 0. A fast approximate tanh (3e-7) was tried first and made a model's outputs drift
by up to 5e-2 at a sensitive step, hence full precision.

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
# 1/k! for k = 1..13: the Taylor series of exp(r) - 1 on |r| <= ln(2)/2 to below 1e-17
_C = tuple(1.0 / math.factorial(k) for k in range(1, 14))


@njit(inline="always", **_JIT)
def _exp_parts(x: float) -> tuple[float, float]:
    """(2^k, q) with exp(x) = 2^k (1 + q): Cody-Waite reduction and a polynomial, no branches."""
    x = min(max(x, -700.0), 700.0)
    k = math.floor(x * _LOG2E + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    # Estrin's scheme: 5 dependent FMAs instead of Horner's 13 (the loops were latency-bound)
    r2 = r * r
    r4 = r2 * r2
    p03 = (_C[0] + _C[1] * r) + (_C[2] + _C[3] * r) * r2
    p47 = (_C[4] + _C[5] * r) + (_C[6] + _C[7] * r) * r2
    p8c = (_C[8] + _C[9] * r) + (_C[10] + _C[11] * r) * r2 + _C[12] * r4
    p = p03 + (p47 + p8c * r4) * r4
    scale = np.int64((np.int64(k) + 1023) << 52).view(np.float64)  # 2^k from its exponent bits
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


@njit(**_JIT)
def _tiled(p: np.ndarray, width: int) -> np.ndarray:
    """p (H,) repeated for `width` columns: a step's (column, unit) entries, flat."""
    out = np.empty(width * p.size)
    for j in range(width):
        out[j * p.size : (j + 1) * p.size] = p
    return out


@njit(inline="always", **_JIT)
def _gate_rows(a: np.ndarray, row: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows row .. row + n of each gate of a (4, N, H), flat."""
    return (a[0, row : row + n].reshape(-1), a[1, row : row + n].reshape(-1), a[2, row : row + n].reshape(-1),
            a[3, row : row + n].reshape(-1))


@njit(**_JIT)
def forward(
    x: np.ndarray, out: np.ndarray, hz: np.ndarray, act: np.ndarray, c: np.ndarray, tanh_c: np.ndarray,
    w_gates: np.ndarray, peeps: np.ndarray, need: np.ndarray, off: np.ndarray,
) -> None:
    """The forward recurrence: x (T, B, I) in, h into out (T, H, B) (zeroed by the caller), and per
    row: hz (N, H + I + 1) = [h(t-1), x(t), 1] (zeroed by the caller: h(-1) = 0), act (4, N, H)
    the gate activations (i, f, g, o), c (N, H) c(t), tanh_c (N, H) tanh(c(t)).

    w_gates (H + I + 1, 4H) = [weight_hh | weight_ih | bias]^T, so a step's pre-activations but
    the peepholes' terms are one product; peeps (3, H): i, f, o.
    """
    n_h, n_in = c.shape[1], x.shape[2]
    width = need[0] if need.size else 0
    pre, pre_rows = np.empty(4 * width * n_h), np.empty((width, 4 * n_h))
    # the peepholes tiled over a step's columns, so the gate loop runs flat over (column, unit)
    p_i, p_f, p_o = _tiled(peeps[0], width), _tiled(peeps[1], width), _tiled(peeps[2], width)
    zero = np.zeros(width * n_h)
    c_flat, tanh_c_flat, h_step = c.reshape(-1), tanh_c.reshape(-1), np.empty(width * n_h)
    for t in range(need.size):
        n, row = need[t], off[t]
        if n == 0:
            break
        size = n * n_h
        for j in range(n):
            for k in range(n_in):
                hz[row + j, n_h + k] = x[t, j, k]
            hz[row + j, n_h + n_in] = 1.0
        np.dot(hz[row : row + n], w_gates, pre_rows[:n])  # (n, 4H), then gate-major for the flat loop
        a = pre[: 4 * size].reshape((4, n, n_h))
        for j in range(n):
            for q in range(4):
                for u in range(n_h):
                    a[q, j, u] = pre_rows[j, q * n_h + u]
        a_i, a_f, a_g, a_o = _gate_rows(a, 0, n)
        i_, f_, g_, o_ = _gate_rows(act, row, n)
        c_prev = c_flat[off[t - 1] * n_h : off[t - 1] * n_h + size] if t > 0 else zero[:size]
        c_new, th_new = c_flat[row * n_h : row * n_h + size], tanh_c_flat[row * n_h : row * n_h + size]
        for e in range(size):  # i and f see c(t-1), o sees c(t)
            i = _sigmoid(a_i[e] + p_i[e] * c_prev[e])
            f = _sigmoid(a_f[e] + p_f[e] * c_prev[e])
            g = _tanh(a_g[e])
            cc = f * c_prev[e] + i * g
            o = _sigmoid(a_o[e] + p_o[e] * cc)
            th = _tanh(cc)
            i_[e], f_[e], g_[e], o_[e], c_new[e], th_new[e], h_step[e] = i, f, g, o, cc, th, o * th
        h = h_step[:size].reshape((n, n_h))
        if t + 1 < need.size:
            hz[off[t + 1] : off[t + 1] + need[t + 1], :n_h] = h[: need[t + 1]]
        for u in range(n_h):
            for j in range(n):
                out[t, u, j] = h[j, u]


@njit(**_JIT)
def backward(
    da: np.ndarray, grad_peep: np.ndarray, grad_out: np.ndarray, act: np.ndarray, c: np.ndarray,
    tanh_c: np.ndarray, w_hh: np.ndarray, peeps: np.ndarray, need: np.ndarray, off: np.ndarray,
) -> None:
    """BPTT through the recurrence: fills da (4, N, H), d loss / d pre-activations (i, f, g, o) of
    each row, from grad_out (T, H, B), d loss / d h; and grad_peep (3, H), the peepholes' gradients."""
    n_h = c.shape[1]
    width = need[0] if need.size else 0
    p_i, p_f, p_o = _tiled(peeps[0], width), _tiled(peeps[1], width), _tiled(peeps[2], width)
    zero = np.zeros(width * n_h)
    dh, back, da_rows = np.empty((width, n_h)), np.empty((width, n_h)), np.empty((width, 4 * n_h))
    carry = np.zeros(width * n_h)  # d loss / d c(t) through step t + 1 (its f and the i, f peepholes)
    sums = np.zeros((3, width * n_h))  # the peepholes' gradients per (column, unit), summed at the end
    dh_flat, c_flat, tanh_c_flat = dh.reshape(-1), c.reshape(-1), tanh_c.reshape(-1)
    for t in range(need.size - 1, -1, -1):
        n, row = need[t], off[t]
        if n == 0:
            continue
        size = n * n_h
        for j in range(n):
            for u in range(n_h):
                dh[j, u] = grad_out[t, u, j]
        n_next = need[t + 1] if t + 1 < need.size else 0
        if n_next > 0:  # dh(t) += da(t + 1) weight_hh, on the columns step t + 1 ran: one product
            rows_next = off[t + 1]
            for j in range(n_next):
                for q in range(4):
                    for u in range(n_h):
                        da_rows[j, q * n_h + u] = da[q, rows_next + j, u]
            np.dot(da_rows[:n_next], w_hh, back[:n_next])
            for j in range(n_next):
                for u in range(n_h):
                    dh[j, u] += back[j, u]
        i_, f_, g_, o_ = _gate_rows(act, row, n)
        d_i, d_f, d_g, d_o = _gate_rows(da, row, n)
        c_prev = c_flat[off[t - 1] * n_h : off[t - 1] * n_h + size] if t > 0 else zero[:size]
        c_now, th_now = c_flat[row * n_h : row * n_h + size], tanh_c_flat[row * n_h : row * n_h + size]
        s_i, s_f, s_o = sums[0], sums[1], sums[2]
        for e in range(size):
            i, f, g, o, th, d = i_[e], f_[e], g_[e], o_[e], th_now[e], dh_flat[e]
            dao = d * th * o * (1.0 - o)
            dc = d * o * (1.0 - th * th) + dao * p_o[e] + carry[e]
            dai = dc * g * i * (1.0 - i)
            daf = dc * c_prev[e] * f * (1.0 - f)
            d_i[e], d_f[e], d_g[e], d_o[e] = dai, daf, dc * i * (1.0 - g * g), dao
            carry[e] = dc * f + dai * p_i[e] + daf * p_f[e]
            s_i[e] += dai * c_prev[e]
            s_f[e] += daf * c_prev[e]
            s_o[e] += dao * c_now[e]
    grad_peep[:] = 0.0
    for j in range(width):
        grad_peep += sums[:, j * n_h : (j + 1) * n_h]
