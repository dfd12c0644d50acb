"""bbt.plugins.models.nominal.check_nominal: the arguments of a model's linearize()."""

from __future__ import annotations

import numpy as np
import pytest

from bbt.plugins.models.nominal import check_nominal


def test_accepts_t_or_t_plus_one_states_and_1d_controls_when_m_is_1():
    s, u, h = check_nominal(np.zeros((4, 3)), np.zeros(4), None, 3, 1)
    assert s.shape == (4, 3) and u.shape == (4, 1) and h is None
    s, u, h = check_nominal([[0.0, 0.0]] * 3, [[1.0, 2.0]] * 2, [0.1, 0.0], 2, 2)
    assert s.dtype == float and u.shape == (2, 2) and np.array_equal(h, [0.1, 0.0])
    s, u, h = check_nominal(np.zeros((0, 2)), np.zeros((0, 1)), None, 2, 1)   # empty
    assert s.shape == (0, 2) and u.shape == (0, 1)


@pytest.mark.parametrize("states, controls, dts, n, m, message", [
    (np.zeros((3, 2)), np.zeros(3), None, 2, 2, r"controls must have shape \(T, 2\), got"),
    (np.zeros((3, 2)), np.zeros((3, 2)), None, 2, 1,
     r"controls must have shape \(T, 1\) or \(T,\), got \(3, 2\)"),
    (np.zeros((5, 2)), np.zeros((3, 1)), None, 2, 1,
     r"states must have shape \(3, 2\) or \(4, 2\) for 3 controls, got \(5, 2\)"),
    (np.zeros((3, 3)), np.zeros((3, 1)), None, 2, 1, "states must have shape"),
    (np.zeros(3), np.zeros((3, 1)), None, 2, 1, "states must have shape"),
    (np.zeros((3, 2)), np.zeros((3, 1)), np.ones(2), 2, 1, r"dts must have shape \(3,\)"),
    (np.zeros((3, 2)), np.zeros((3, 1)), [0.1, -0.1, 0.1], 2, 1, "finite and non-negative"),
    (np.zeros((3, 2)), np.zeros((3, 1)), [0.1, np.nan, 0.1], 2, 1, "finite and non-negative"),
])
def test_rejects(states, controls, dts, n, m, message):
    with pytest.raises(ValueError, match=message):
        check_nominal(states, controls, dts, n, m)
