"""The STR's Python API takes the known sign of b1 as any number equal to ±1."""
from __future__ import annotations

import numpy as np
import pytest

from anc_control.str import SelfTuningRegulator


@pytest.mark.parametrize('sign, expected', [(1.0, 1), (-1.0, -1), (np.int64(-1), -1),
                                            (np.float64(1.0), 1), (1, 1)])
def test_a_number_equal_to_plus_or_minus_one_is_accepted_as_the_int(sign, expected):
    s = SelfTuningRegulator(n=4, m=4, beta1_sign=sign)
    assert s.settings['beta1_sign'] == expected and type(s.settings['beta1_sign']) is int
    s.configure(beta1_sign=-expected * 1.0)
    assert s.settings['beta1_sign'] == -expected


@pytest.mark.parametrize('sign', [0.5, 2, True, float('nan'), '1'])
def test_anything_else_is_refused_naming_the_parameter(sign):
    with pytest.raises(ValueError, match='beta1_sign'):
        SelfTuningRegulator(n=4, m=4, beta1_sign=sign)
