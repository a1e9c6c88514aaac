import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d, median_filter

from pourcli.signal import CausalWeightFilter, offline_filter, tick_mean


@pytest.mark.parametrize("n", [1, 2, 5, 20, 21, 22, 200])
def test_causal_filter_matches_the_scipy_expression(n):
    rng = np.random.default_rng(n)
    ticks = np.cumsum(rng.normal(size=n)) + rng.normal(scale=3, size=n)
    ticks[n // 2] += 40  # a spike: the median must take it out exactly as scipy does
    f = CausalWeightFilter()
    online = [f.update(x) for x in ticks]
    expected = [gaussian_filter1d(median_filter(ticks[: t + 1], size=5), sigma=2)[-1] for t in range(n)]
    np.testing.assert_allclose(online, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(offline_filter(ticks), expected, rtol=0, atol=1e-12)


def test_filter_uses_only_the_past():
    a = np.r_[np.zeros(50), np.ones(50)]
    b = np.r_[np.zeros(50), np.full(50, 100.0)]
    fa, fb = CausalWeightFilter(), CausalWeightFilter()
    out_a = [fa.update(x) for x in a]
    out_b = [fb.update(x) for x in b]
    assert out_a[:50] == out_b[:50]


def test_tick_mean_averages_and_holds():
    assert tick_mean(np.array([1.0, 2.0, 3.0]), hold=9.0) == 2.0
    assert tick_mean(np.array([]), hold=9.0) == 9.0


def test_a_nan_tick_is_not_hidden_by_the_median():
    """A NaN sample shows in the filtered weight for as long as it is within the filters' reach
    (the policy then faults), rather than being sorted out of a median as if it were a number."""
    ticks = np.linspace(0.0, 50.0, 80)
    ticks[40] = np.nan
    f = CausalWeightFilter()
    out = np.array([f.update(x) for x in ticks])
    assert np.flatnonzero(np.isnan(out)).tolist() == list(range(40, 51))
