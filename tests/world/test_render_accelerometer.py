"""LIS302DL-like quantisation: 18 mg/digit, 8-bit saturation, 100 Hz sample-and-hold, deterministic."""

import numpy as np
import pytest

from phone_app.vision import classify_motion
from world.accelerometer import Accelerometer


def test_quantisation_and_saturation():
    acc = Accelerometer(np.random.default_rng(0), noise_digits=0.0)
    assert acc.quantise((0.0, 0.0, 1.0)) == (0, 0, 56)  # 1000 mg / 18 = 55.6
    assert acc.quantise((0.018, -0.036, 0.0)) == (1, -2, 0)
    assert acc.quantise((5.0, -5.0, 2.0)) == (127, -128, 111)


def test_100hz_sample_and_hold():
    acc = Accelerometer(np.random.default_rng(0), noise_digits=0.0)
    assert acc.read(0, (0, 0, 1.0)) == (0, 0, 56)
    assert acc.read(5_000, (0, 0, 0.5)) == (0, 0, 56)  # same 10 ms period
    assert acc.read(10_000, (0, 0, 0.5)) == (0, 0, 28)


def test_deterministic_noise_and_errors():
    a = Accelerometer(np.random.default_rng(3)).samples([(0, 0, 1.0)] * 50)
    b = Accelerometer(np.random.default_rng(3)).samples([(0, 0, 1.0)] * 50)
    assert a.dtype == np.int8 and np.array_equal(a, b) and len(set(a[:, 2].tolist())) > 1
    with pytest.raises(ValueError, match="ax, ay, az"):
        Accelerometer(np.random.default_rng(0)).quantise((1.0, 2.0))


def test_phone_tells_stepping_from_standing_from_quantised_samples():
    rng = np.random.default_rng(1)
    acc = Accelerometer(rng)
    t = np.arange(40) / 100.0
    standing = acc.samples([(0.0, 0.0, 1.0)] * 40)
    walking = acc.samples([(0.1 * np.sin(2 * np.pi * 2.5 * s), 0.0, 1.0 + 0.25 * np.sin(2 * np.pi * 5 * s))
                           for s in t])
    assert classify_motion(standing) == "standing"
    assert classify_motion(walking) == "stepping"
    assert classify_motion(acc.samples([(1.0, 0.0, 0.05)] * 40)) == "fallen"
