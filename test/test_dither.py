"""Dither generator: distributions, reproducibility, frame == successive samples."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anc_control.dither import Dither


@pytest.mark.parametrize('distribution', ['uniform', 'gaussian'])
@pytest.mark.parametrize('sizes', [[1, 7, 100, 3], [250], [0, 5, 0, 64]])
def test_frames_equal_successive_samples(distribution, sizes):
    one = Dither(0.7, distribution, seed=11)
    blocks = Dither(0.7, distribution, seed=11)
    total = sum(sizes)
    singles = np.array([one.sample() for _ in range(total)])
    framed = np.concatenate([blocks.frame(s) for s in sizes])
    assert framed.shape == (total,)
    np.testing.assert_array_equal(singles, framed)   # bit-identical
    assert one.position == blocks.position == total


@pytest.mark.parametrize('distribution', ['uniform', 'gaussian'])
def test_mixed_sample_and_frame_interleave(distribution):
    a = Dither(1.0, distribution, seed=3)
    b = Dither(1.0, distribution, seed=3)
    ref = a.frame(40)
    got = [b.sample(), *b.frame(10), b.sample(), *b.frame(28)]
    np.testing.assert_array_equal(ref, np.array(got))


def test_uniform_range_and_moments():
    d = Dither(0.5, 'uniform', seed=1).frame(200_000)
    assert d.min() >= -0.5 and d.max() < 0.5
    assert d.min() < -0.499 and d.max() > 0.499
    assert abs(d.mean()) < 0.005
    assert d.var() == pytest.approx(0.25 / 3.0, rel=0.01)


def test_gaussian_std_is_amplitude():
    d = Dither(2.0, 'gaussian', seed=1).frame(200_000)
    assert abs(d.mean()) < 0.02
    assert d.std() == pytest.approx(2.0, rel=0.01)
    assert Dither(2.0, 'gaussian').variance() == 4.0


def test_seed_reproducible_reset_and_independent():
    a = Dither(1.0, seed=5)
    first = a.frame(50)
    a.reset()
    assert a.position == 0
    np.testing.assert_array_equal(a.frame(50), first)
    np.testing.assert_array_equal(Dither(1.0, seed=5).frame(50), first)
    assert not np.array_equal(Dither(1.0, seed=6).frame(50), first)


def test_white_spectrum():
    d = Dither(1.0, seed=2).frame(50_000)
    r = [np.dot(d[:-lag], d[lag:]) / np.dot(d, d) for lag in (1, 2, 5, 17)]
    assert max(abs(x) for x in r) < 0.02


def test_zero_amplitude_and_none_seed():
    assert not Dither(0.0, seed=1).frame(10).any()
    x = Dither(1.0, seed=None)
    v = x.frame(5)
    x.reset()
    np.testing.assert_array_equal(x.frame(5), v)   # reset restarts even an OS-seeded sequence


@pytest.mark.parametrize('kwargs, name', [
    ({'amplitude': -1.0}, 'amplitude'),
    ({'amplitude': float('nan')}, 'amplitude'),
    ({'distribution': 'laplace'}, 'distribution'),
    ({'seed': -1}, 'seed'),
    ({'seed': 1.5}, 'seed'),
])
def test_invalid_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Dither(**kwargs)
    with pytest.raises(ValueError, match='n must'):
        Dither().frame(-1)


@settings(max_examples=40, deadline=None)
@given(sizes=st.lists(st.integers(0, 300), max_size=8), seed=st.integers(0, 2**32 - 1),
       distribution=st.sampled_from(['uniform', 'gaussian']), amplitude=st.floats(0.0, 10.0))
def test_any_frame_split_equals_samples(sizes, seed, distribution, amplitude):
    a = Dither(amplitude, distribution, seed)
    b = Dither(amplitude, distribution, seed)
    framed = np.concatenate([np.zeros(0)] + [a.frame(s) for s in sizes])
    singles = np.array([b.sample() for _ in range(sum(sizes))])
    np.testing.assert_array_equal(framed, singles)


@settings(max_examples=40, deadline=None)
@given(parts=st.lists(st.tuples(st.booleans(), st.integers(0, 400)), max_size=8),
       seed=st.integers(0, 2**32 - 1), distribution=st.sampled_from(['uniform', 'gaussian']))
def test_samples_and_frames_in_any_order_are_the_sequence(parts, seed, distribution):
    """sample() draws ahead from the generator; runs of samples and frames in any order, across
    its blocks, and after a reset, are the one sequence the generator gives."""
    a = Dither(0.5, distribution, seed)
    b = Dither(0.5, distribution, seed)
    total = sum(n for _, n in parts)
    ref = b.frame(total)
    got = []
    for single, n in parts:
        got.extend([a.sample() for _ in range(n)] if single else a.frame(n))
    np.testing.assert_array_equal(np.array(got, dtype=np.float64).reshape(-1), ref)
    assert a.position == total
    a.reset()
    np.testing.assert_array_equal(a.frame(total), ref)
