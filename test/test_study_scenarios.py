"""Re-convergence after a change of the disturbance (anc_control.metrics.reconvergence)."""
import math

import numpy as np

from anc_control.metrics import reconvergence


def _curve(n_windows, change_dip, final, tau, noise=0.0, seed=0):
    """A post-change running attenuation: starts at ``change_dip`` dB, recovers exponentially
    (time constant ``tau`` windows) to ``final`` dB, plus white scatter."""
    k = np.arange(n_windows, dtype=float)
    rng = np.random.default_rng(seed)
    return final + (change_dip - final) * np.exp(-k / tau) + noise * rng.standard_normal(n_windows)


class TestReconvergence:
    """anc_control.metrics.reconvergence on synthetic running-attenuation curves."""

    W = 500

    def test_recovery_time_is_the_first_window_back_within_1_db(self):
        db = _curve(20, 8.0, 18.0, 2.0)
        # 18 − 10·exp(−k/2) >= 17 first at k = ceil(2·ln 10) = 5
        r = reconvergence(db, 18.0, self.W, 20 * self.W)
        assert r == {'reconverged': True, 'samples': 5 * self.W}
        # the tolerance is one-sided and 1 dB: with a 3 dB tolerance it comes back sooner
        assert reconvergence(db, 18.0, self.W, 20 * self.W, tolerance_db=3.0)['samples'] == 3 * self.W

    def test_a_run_that_falls_straight_to_its_new_level_took_no_time(self):
        db = np.full(16, 9.0)
        db[0] = 8.5                                    # less than 1 dB below the final level
        assert reconvergence(db, 9.0, self.W, 16 * self.W) == {'reconverged': True, 'samples': 0}

    def test_a_curve_still_rising_has_not_reconverged(self):
        db = np.linspace(5.0, 20.0, 16)                # +7.5 dB over the second half
        assert reconvergence(db, 19.0, self.W, 16 * self.W) == {'reconverged': False, 'samples': None}

    def test_scatter_does_not_make_a_plateau_a_trend(self):
        db = _curve(16, 10.0, 17.0, 1.5, noise=1.5, seed=3)
        r = reconvergence(db, 17.0, self.W, 16 * self.W)
        assert r['reconverged'] and 0 < r['samples'] <= 6 * self.W

    def test_no_level_or_no_windows(self):
        assert not reconvergence(np.full(10, 5.0), math.nan, self.W, 10 * self.W)['reconverged']
        assert not reconvergence(np.zeros(0), 5.0, self.W, 0)['reconverged']
        assert not reconvergence(np.full(10, -5.0), 5.0, self.W, 10 * self.W)['reconverged']
