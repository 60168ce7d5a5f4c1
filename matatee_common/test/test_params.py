"""matatee_common.params.finite_vector: the array check the nodes share."""
import math

import pytest

from matatee_common.params import ParameterError, finite_vector


def test_finite_vector_accepts_n_finite_numbers_and_names_the_parameter_otherwise():
    check = finite_vector('kp', 3, minimum=0.0, what='numbers (x, y, z in {W})')
    check([5.0, 5, 0.0])
    for bad in ([1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [1.0, math.nan, 2.0], [1.0, -0.1, 2.0],
                [1.0, math.inf, 2.0]):
        with pytest.raises(ParameterError, match=r"'kp' must be 3 finite numbers \(x, y, z in \{W\}\) >= 0"):
            check(bad)
    finite_vector('tool_offset', 6)([-1.0, 0, 0, 0, 0, 0])      # no minimum: negatives allowed
    with pytest.raises(ParameterError, match="'mount_rpy' must be 3 finite angles in rad"):
        finite_vector('mount_rpy', 3, what='angles in rad')([0.0, 0.0])
