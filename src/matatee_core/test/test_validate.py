"""The shared argument checks: value returned as float, a clear error naming the argument."""

import math

import numpy as np
import pytest

from matatee_core import validate


def test_positive_and_nonneg_bounds_and_messages():
    assert validate.positive(2, 'x') == 2.0 and isinstance(validate.positive(2, 'x'), float)
    assert validate.positive(math.inf, 'lim', allow_inf=True) == math.inf
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match='x must be positive and finite'):
            validate.positive(bad, 'x')
    with pytest.raises(ValueError, match=r'lim must be positive \(inf allowed\)'):
        validate.positive(math.nan, 'lim', allow_inf=True)
    assert validate.nonneg(0, 'y') == 0.0
    for bad in (-1e-12, math.nan, math.inf):
        with pytest.raises(ValueError, match='y must be finite and >= 0'):
            validate.nonneg(bad, 'y')
    with pytest.raises(ValueError, match='z must be a real number'):
        validate.nonneg('a', 'z')


def test_vec3_and_unit3():
    np.testing.assert_array_equal(validate.vec3([1, 2, 3], 'v'), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match='v'):
        validate.vec3([1, 2], 'v')
    np.testing.assert_allclose(validate.unit3([0, 0, 2], 'u'), [0, 0, 1])
    with pytest.raises(ValueError, match='u'):
        validate.unit3([0, 0, 0], 'u')
