"""Encoders: quantization to ticks, bounded error, the tick^2/12 per-reading variance, seeded phases."""
import math

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.encoders import EncoderSettings, Encoders

ROBOT = load_robot()
N = int(ROBOT["wheels"]["encoder_ticks"])
TICK = 2 * math.pi / N


def test_zero_phase_is_floor_of_ticks():
    enc = Encoders(ROBOT, EncoderSettings(random_phase=False))
    assert enc.ticks_per_rev == N and enc.tick == pytest.approx(TICK, abs=1e-15)
    phi = np.array([0.0, 2.5 * TICK, -0.5 * TICK])
    np.testing.assert_array_equal(enc.counts(phi), [0, 2, -1])
    np.testing.assert_allclose(enc.read(phi), [0.0, 2 * TICK, -TICK], atol=1e-15)
    np.testing.assert_allclose(enc.read([2 * math.pi, -2 * math.pi, 4 * math.pi]),
                               [2 * math.pi, -2 * math.pi, 4 * math.pi], atol=1e-12)


def test_random_phase_readings_are_quantized_and_within_a_tick():
    enc = Encoders(ROBOT, EncoderSettings(), np.random.default_rng(7))
    np.testing.assert_array_equal(enc.read([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0])
    rng = np.random.default_rng(1)
    phi = rng.uniform(-50, 50, (5000, 3))
    meas = np.array([enc.read(p) for p in phi])
    q = meas / TICK
    np.testing.assert_allclose(q, np.round(q), atol=1e-6)               # whole ticks
    err = meas - phi
    assert np.all(np.abs(err) < TICK)
    # single-reading error {o} - U: mean {o} - 1/2 ticks, variance tick^2 / 12
    np.testing.assert_allclose(err.var(axis=0) / (TICK ** 2 / 12), 1.0, atol=0.1)
    np.testing.assert_allclose(err.mean(axis=0) / TICK, enc.phase - 0.5, atol=0.03)
    # monotonic
    grid = np.linspace(0, 0.01, 2001)
    c = np.array([enc.counts([g, g, g]) for g in grid])
    assert np.all(np.diff(c, axis=0) >= 0)


def test_seeded_phases_and_overrides():
    a = Encoders(ROBOT, EncoderSettings(), np.random.default_rng(3))
    b = Encoders(ROBOT, EncoderSettings(), np.random.default_rng(3))
    np.testing.assert_array_equal(a.phase, b.phase)
    e = Encoders(ROBOT, EncoderSettings(ticks_per_rev=100, random_phase=False))
    assert e.tick == pytest.approx(2 * math.pi / 100)
    np.testing.assert_allclose(e.read([1.0, 1.0, 1.0]), [math.floor(100 / (2 * math.pi)) * 2 * math.pi / 100] * 3)
    with pytest.raises(ValueError, match="ticks_per_rev"):
        EncoderSettings(ticks_per_rev=-4)
    with pytest.raises(ValueError, match="ticks_per_rev"):
        EncoderSettings(ticks_per_rev=2.5)
