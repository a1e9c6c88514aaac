"""The simulated scale: 1 kHz, second-order platform, noise, ~1% nonlinearity, drift, quantization."""

import numpy as np
import pytest

from pourcli.rig.sim import ScaleSpec, SimScale

QUIET = dict(noise_g=0.0, drift_g_s=0.0, drift_walk_g_sqrt_s=0.0)


def scale(load: float = 200.0, seed: int = 0, **spec) -> SimScale:
    return SimScale(ScaleSpec(**spec), np.random.default_rng(seed), load)


def test_platform_is_second_order_and_settles():
    s = scale(100.0, nonlinearity=0.0, resolution_g=1e-6, **QUIET)
    y = s.sample(np.full(1000, 200.0))  # a 100 g step
    assert y[0] < 101.0  # it cannot jump
    assert y.max() > 201.0  # underdamped: it rings past the new load
    assert y[-100:] == pytest.approx(200.0, abs=0.01)


def test_noise_level():
    y = scale(200.0, nonlinearity=0.0, resolution_g=1e-6, drift_g_s=0.0, drift_walk_g_sqrt_s=0.0).sample(
        np.full(5000, 200.0)
    )
    assert np.std(y) == pytest.approx(0.3, rel=0.1)


def test_nonlinearity_is_about_one_percent_at_full_scale():
    s = scale(453.6, resolution_g=1e-6, **QUIET)
    y = s.sample(np.full(10, 453.6))
    assert y.mean() - 453.6 == pytest.approx(4.5, abs=0.1)  # the paper's 0.01 lbf at 1 lbf
    assert scale(10.0, resolution_g=1e-6, **QUIET).sample(np.full(10, 10.0)).mean() == pytest.approx(10.0, abs=0.01)


def test_drift_over_300_s_is_a_few_grams():
    drifts = []
    for seed in range(5):
        s = scale(453.6, seed=seed, noise_g=0.0, nonlinearity=0.0, resolution_g=1e-6)
        y = s.sample(np.full(300_000, 453.6))
        drifts.append(abs(y[-1000:].mean() - y[:1000].mean()))
    assert max(drifts) > 0.3  # it does drift
    assert max(drifts) < 6.0  # by a few grams at most (paper: ~4.5 g with nonlinearity)


def test_quantization():
    y = scale(123.4, resolution_g=0.05).sample(np.full(500, 123.4))
    assert np.allclose(y / 0.05, np.round(y / 0.05), atol=1e-6)
    assert len(np.unique(y)) > 3  # noise spans several steps


def test_chunking_does_not_change_the_readings():
    load = np.concatenate([np.full(300, 200.0), np.full(700, 250.0)])
    whole = scale(200.0, seed=7).sample(load)
    parts = scale(200.0, seed=7)
    chunked = np.concatenate([parts.sample(load[:17]), parts.sample(load[17:400]), parts.sample(load[400:])])
    assert np.allclose(whole, chunked, atol=1e-9)
