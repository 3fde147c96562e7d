"""Table trigonometry, atan2, integer sqrt and the integer RNG against float references."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from phone_app import fixedpoint as fx


def test_sin_cos_within_1e_3_of_float():
    a = np.arange(0, 65536, 3)
    ref = a * 2 * math.pi / 65536
    assert np.abs(fx.sin_q14(a) / fx.Q14 - np.sin(ref)).max() < 1e-3
    assert np.abs(fx.cos_q14(a) / fx.Q14 - np.cos(ref)).max() < 1e-3
    assert fx.sin_q14(16384) == fx.Q14 and fx.cos_q14(0) == fx.Q14 and fx.cos_q14(32768) == -fx.Q14


@given(st.integers(-100_000, 100_000), st.integers(-100_000, 100_000))
def test_atan2_within_0_1_degree(y, x):
    if x == 0 and y == 0:
        assert fx.atan2_bau(0, 0) == 0
        return
    ref = fx.bau_from_rad(math.atan2(y, x))
    assert abs(fx.wrap_bau_signed(fx.atan2_bau(y, x) - ref)) <= 19  # 0.1 deg


@given(st.integers(0, 2**62))
def test_isqrt_array_is_floor_sqrt(v):
    r = int(fx.isqrt_array([v])[0])
    assert r * r <= v < (r + 1) * (r + 1)
    assert fx.isqrt(v) == r


def test_isqrt_rejects_negative():
    with pytest.raises(ValueError):
        fx.isqrt_array([-1])


def test_rng_is_deterministic_and_seed_dependent():
    a = fx.IntRng(7, lanes=10).u32(25)
    b = fx.IntRng(7, lanes=10).u32(25)
    c = fx.IntRng(8, lanes=10).u32(25)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.dtype == np.int64 and a.min() >= 0 and a.max() < 2**32


def test_rng_below_and_normal_statistics():
    r = fx.IntRng(1, lanes=64)
    u = r.below(20000, 10)
    assert u.min() == 0 and u.max() == 9
    counts = np.bincount(u, minlength=10)
    assert counts.min() > 1800
    g = r.normal(40000, 500)
    assert abs(g.mean()) < 10 and abs(g.std() - 500) < 15
    assert np.abs(g).max() <= 500 * 3.47
    with pytest.raises(ValueError):
        r.below(1, 0)


def test_polar_to_xy_and_wrap():
    dx, dy = fx.polar_to_xy_mm(1000, fx.bau_from_deg(90))
    assert abs(dx) <= 1 and dy == 1000
    assert fx.wrap_bau(-1) == 65535 and fx.wrap_bau_signed(40000) == 40000 - 65536
    assert abs(fx.rad_from_bau(fx.bau_from_rad(1.0)) - 1.0) < 1e-4
