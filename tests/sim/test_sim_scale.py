"""The simulated scale's classes: step response and delay, rate, noise, drift, nonlinearity,
quantization, the stability flag and the arrival stamps."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pourcli.errors import BadInput
from pourcli.rig.sim import ScaleSpec, SimScale
from pourcli.rig.sim.scale import (
    DEFAULT_SCALE_CLASS,
    SCALE_CLASSES,
    UnknownScaleClass,
    scale_spec,
    step_response,
)

DT = 0.001
QUIET = dict(noise_g=0.0, drift_g_s=0.0, drift_walk_g_sqrt_s=0.0)

# The stated ranges each class's step response must fall in (README.md "Scale classes"):
# (dead time, 10-90% rise, settling to 1%) in seconds, and the rate in samples/s.
STATED = {
    "ft-sensor": ((0.001, 0.010), (0.005, 0.030), (0.05, 0.25), 1000.0),
    "lab-balance": ((0.05, 0.25), (0.15, 0.45), (0.3, 1.0), 20.0),
    "load-cell": ((0.05, 0.25), (0.2, 0.4), (0.35, 0.7), 10.0),
    "load-cell-80": ((0.005, 0.06), (0.02, 0.06), (0.05, 0.25), 80.0),
}


def scale(spec: ScaleSpec | str = DEFAULT_SCALE_CLASS, load: float = 200.0, seed: int = 0, **changes) -> SimScale:
    base = SCALE_CLASSES[spec] if isinstance(spec, str) else spec
    return SimScale(replace(base, **changes), np.random.default_rng(seed), load, DT)


def run(s: SimScale, load: np.ndarray, read_every: int = 17) -> tuple[np.ndarray, np.ndarray, list]:
    """Feed `load` (one value per ms) in reads of `read_every` substeps; every sample that arrived."""
    ts, gs, flags = [], [], []
    for start in range(0, len(load), read_every):
        chunk = load[start:start + read_every]
        t, g, stable = s.sample(chunk, (start + len(chunk)) * DT)
        ts.append(t.copy())
        gs.append(g.copy())
        flags.append(stable)
    return np.concatenate(ts), np.concatenate(gs), flags


def test_the_classes_are_data_and_the_default_is_the_papers_sensor():
    assert DEFAULT_SCALE_CLASS == "ft-sensor" and set(SCALE_CLASSES) >= {"ft-sensor", "lab-balance", "load-cell"}
    assert all(spec.name == name for name, spec in SCALE_CLASSES.items())
    assert scale_spec("lab-balance") is SCALE_CLASSES["lab-balance"]
    with pytest.raises(UnknownScaleClass, match="unknown scale class 'kitchen'.*ft-sensor") as e:
        scale_spec("kitchen")
    assert isinstance(e.value, BadInput)


@pytest.mark.parametrize("name", list(STATED))
def test_step_response_and_delay_are_in_the_stated_ranges(name):
    (dead_lo, dead_hi), (rise_lo, rise_hi), (settle_lo, settle_hi), rate = STATED[name]
    r = step_response(SCALE_CLASSES[name])
    assert dead_lo <= r.dead_time_s <= dead_hi
    assert rise_lo <= r.rise_s <= rise_hi
    assert settle_lo <= r.settle_s <= settle_hi
    assert r.rate_hz == pytest.approx(rate, rel=0.02)


def test_the_slow_classes_are_slower_than_the_papers_sensor():
    fast = step_response(SCALE_CLASSES["ft-sensor"])
    for name in ("lab-balance", "load-cell"):
        slow = step_response(SCALE_CLASSES[name])
        assert slow.dead_time_s > 10 * fast.dead_time_s and slow.rise_s > 10 * fast.rise_s


@pytest.mark.parametrize("name", list(STATED))
def test_rate_and_arrival_stamps(name):
    spec = SCALE_CLASSES[name]
    s = scale(name)
    seconds = 4.0
    t, g, _ = run(s, np.full(int(seconds / DT), 200.0))
    assert len(t) == pytest.approx(spec.rate_hz * seconds, abs=spec.rate_hz * 0.05 + 3)
    # Lines that reach the adapter between two of its timer ticks reach the host together.
    assert np.all(np.diff(t) >= 0) and t[-1] <= seconds + 1e-12
    # Output k is measured at k / rate and stamped when it reaches the host: later by the wire
    # time, then up to a latency-timer tick and a USB frame.
    measured = np.arange(1, len(t) + 1) * max(DT, 1.0 / spec.rate_hz)
    late = t - measured
    link = spec.link
    assert late.min() >= link.fixed_s + link.wire_s - 1e-9
    assert late.max() <= link.fixed_s + link.wire_s + link.latency_timer_s + link.usb_frame_s + 1e-9
    if link.latency_timer_s:
        assert late.max() - late.min() > link.latency_timer_s / 2  # the timer spreads the arrivals


def test_a_sample_is_handed_over_only_once_it_has_arrived():
    s = scale("lab-balance")
    t1, _, _ = s.sample(np.full(1000, 200.0), 1.0)
    t2, _, _ = s.sample(np.zeros(0), 1.05)  # no new load, but samples still on the wire arrive
    assert t1[-1] <= 1.0 < t2[0] <= 1.05
    assert len(t1) < 20  # 20 measured in the first second, the last still on its way


@pytest.mark.parametrize(("name", "sigma"), [("ft-sensor", 0.3), ("lab-balance", 0.01), ("load-cell", 0.15),
                                             ("load-cell-80", 0.27)])
def test_noise_level(name, sigma):
    spec = SCALE_CLASSES[name]
    s = scale(name, drift_g_s=0.0, drift_walk_g_sqrt_s=0.0, resolution_g=1e-6)
    _, g, _ = run(s, np.full(int(2000 / spec.rate_hz / DT) + 1000, 200.0))
    assert np.std(g[5:]) == pytest.approx(sigma, rel=0.15)


def test_the_load_cell_drifts_more_than_the_ft_sensor():
    def rms_drift(name: str) -> float:
        drifts = []
        for seed in range(24):
            _, g, _ = run(scale(name, seed=seed, noise_g=0.0, nonlinearity=0.0, resolution_g=1e-6),
                          np.full(60_000, 200.0), read_every=5000)
            drifts.append(g[-1] - g[0])
        return float(np.sqrt(np.mean(np.square(drifts))))

    # Expected over 60 s: ~0.36 g (ft-sensor) and ~0.85 g (load-cell).
    assert rms_drift("load-cell") > 1.5 * rms_drift("ft-sensor") > 0.1


def test_drift_over_300_s_is_a_few_grams():
    drifts = []
    for seed in range(5):
        _, y, _ = run(scale(load=453.6, seed=seed, noise_g=0.0, nonlinearity=0.0, resolution_g=1e-6),
                      np.full(300_000, 453.6), read_every=1000)
        drifts.append(abs(y[-1000:].mean() - y[:1000].mean()))
    assert max(drifts) > 0.3  # it does drift
    assert max(drifts) < 6.0  # by a few grams at most (paper: ~4.5 g with nonlinearity)


def test_platform_is_second_order_and_settles():
    _, y, _ = run(scale(load=100.0, nonlinearity=0.0, resolution_g=1e-6, **QUIET), np.full(1000, 200.0))
    assert y[0] < 101.0  # it cannot jump
    assert y.max() > 201.0  # underdamped: it rings past the new load
    assert y[-100:] == pytest.approx(200.0, abs=0.01)


def test_nonlinearity_is_about_one_percent_at_full_scale():
    _, y, _ = run(scale(load=453.6, resolution_g=1e-6, **QUIET), np.full(50, 453.6))
    assert y.mean() - 453.6 == pytest.approx(4.5, abs=0.1)  # the paper's 0.01 lbf at 1 lbf
    _, y, _ = run(scale(load=10.0, resolution_g=1e-6, **QUIET), np.full(50, 10.0))
    assert y.mean() == pytest.approx(10.0, abs=0.01)


@pytest.mark.parametrize(("name", "gain"), [("lab-balance", 1.002), ("load-cell", 0.97)])
def test_an_unadjusted_scale_has_a_span_error(name, gain):
    _, y, _ = run(scale(name, load=400.0, nonlinearity=0.0, resolution_g=1e-6, **QUIET), np.full(2000, 400.0))
    assert y[-5:].mean() == pytest.approx(400.0 * gain, abs=0.01)


@pytest.mark.parametrize(("name", "resolution"), [("ft-sensor", 0.05), ("lab-balance", 0.01)])
def test_quantization(name, resolution):
    _, y, _ = run(scale(name, load=123.4), np.full(20_000, 123.4))
    assert np.allclose(y / resolution, np.round(y / resolution), atol=1e-6)
    assert len(np.unique(y)) > 3  # noise spans several steps


@pytest.mark.parametrize("name", list(STATED))
def test_chunking_does_not_change_the_readings(name):
    load = np.concatenate([np.full(1300, 200.0), np.full(2700, 250.0)])
    t1, g1, _ = run(scale(name, seed=7), load, read_every=17)
    t2, g2, _ = run(scale(name, seed=7), load, read_every=500)
    n = min(len(t1), len(t2))
    assert n > 30 and np.allclose(t1[:n], t2[:n]) and np.allclose(g1[:n], g2[:n], atol=1e-9)


def test_the_lab_balance_flags_stable_and_unstable_readings():
    s = scale("lab-balance", load=200.0)
    load = np.concatenate([np.full(2000, 200.0), np.full(3000, 300.0)])
    t, g, flags = run(s, load)
    stable = np.concatenate(flags)
    assert stable.dtype == bool and len(stable) == len(t)
    at_rest = (t > 1.0) & (t < 2.0)
    moving = (t > 2.1) & (t < 2.4)
    settled = t > 3.5
    assert stable[at_rest].all() and not stable[moving].any() and stable[settled].all()


@pytest.mark.parametrize("name", ["ft-sensor", "load-cell", "load-cell-80"])
def test_the_other_classes_send_no_stability_flag(name):
    _, _, flags = run(scale(name), np.full(1000, 200.0))
    assert all(f is None for f in flags)


def test_a_read_costs_a_block_product_not_a_python_loop_per_sample():
    # The per-substep path is vectorized: a long read gives exactly the same samples as many short ones.
    load = 200.0 + 50.0 * np.sin(np.arange(3000) * DT * 2 * math.pi)
    _, a, _ = run(scale(seed=3), load, read_every=3000)
    _, b, _ = run(scale(seed=3), load, read_every=1)
    assert len(a) == len(b) and np.allclose(a, b, atol=1e-9)


@pytest.mark.parametrize("name", sorted(SCALE_CLASSES))
@pytest.mark.parametrize("dt", [0.0005, 0.001, 0.002])
def test_the_numpy_discretization_equals_scipys_zero_order_hold(name: str, dt: float) -> None:
    from scipy.signal import cont2discrete

    from pourcli.rig.sim.scale import _linear_chain

    spec = SCALE_CLASSES[name]
    wn = 2.0 * math.pi * spec.natural_hz
    p = 2 + len(spec.filter_tau_s)
    a, b = np.zeros((p, p)), np.zeros((p, 1))
    a[0, 1], a[1, 0], a[1, 1], b[1, 0] = 1.0, -wn * wn, -2.0 * spec.damping * wn, wn * wn
    for i, tau in enumerate(spec.filter_tau_s, start=2):
        a[i, i - 1 if i > 2 else 0], a[i, i] = 1.0 / tau, -1.0 / tau
    a_d, b_d, *_ = cont2discrete((a, b, np.eye(p), np.zeros((p, 1))), dt, method="zoh")
    got_a, got_b, _ = _linear_chain(spec, dt)
    np.testing.assert_allclose(got_a, a_d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_b, b_d[:, 0], rtol=0, atol=1e-12)
