"""Float sorting by integer keys against numpy's sort, on any floats (subnormals, infinities, NaN, signed zeros)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from nsac_jax.util.compat import enable_x64
from nsac_jax.util.sorting import from_keys, sort_floats, sortable_keys

N = 24  # one shape, so every example reuses the compiled function
sort32 = jax.jit(sort_floats)


def assert_sorted_like_numpy(got: np.ndarray, x: np.ndarray) -> None:
    want = np.sort(x)  # numpy: NaNs last, the order of finite values exact (subnormals included)
    assert np.array_equal(got, want, equal_nan=True)
    assert not np.any(np.signbit(got[got == 0]))  # -0.0 comes back as 0.0 (it ties with it)


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float32, N, elements=st.floats(width=32, allow_nan=True, allow_infinity=True,
                                                     allow_subnormal=True)))
def test_float32_sort_matches_numpy(x):
    assert_sorted_like_numpy(np.asarray(sort32(jnp.asarray(x))), x)


def test_float64_sort_matches_numpy_and_keys_round_trip():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(size=40) * 10.0 ** rng.integers(-320, 300, 40),
                        [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324]])
    rng.shuffle(x)
    with enable_x64(True):
        got = np.asarray(jax.jit(sort_floats)(jnp.asarray(x)))
        keys = sortable_keys(jnp.asarray(x))
        assert keys.dtype == jnp.int64
        back = np.asarray(from_keys(keys, jnp.float64))
    assert_sorted_like_numpy(got, x)
    nonzero = ~np.isnan(x) & (x != 0)
    assert np.array_equal(back[nonzero].view(np.int64), x[nonzero].view(np.int64))  # bit for bit


def test_sort_along_an_axis_of_a_batch():
    x = np.random.default_rng(1).normal(size=(3, 5, 7)).astype(np.float32)
    for axis in (0, 1, -1):
        np.testing.assert_array_equal(np.asarray(sort_floats(jnp.asarray(x), axis)), np.sort(x, axis))


def test_half_precision_sorts_and_other_dtypes_are_refused():
    rng = np.random.default_rng(2)
    for dtype in (jnp.float16, jnp.bfloat16):
        x = jnp.asarray(np.append(rng.normal(size=30) * 100, [np.inf, -np.inf, np.nan, 0.0, -0.0]), dtype)
        want = np.sort(np.asarray(x, np.float32))  # every half value is exact in float32
        assert_sorted_like_numpy(np.asarray(sort_floats(x), np.float32), want)
    for bad in (jnp.arange(4), jnp.zeros(4, jnp.float8_e4m3fn)):
        with pytest.raises(TypeError, match="sortable_keys: expected float16, bfloat16, float32 or float64"):
            sortable_keys(bad)
