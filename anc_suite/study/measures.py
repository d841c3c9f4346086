"""What one seed's run measured: the attenuation, the floors, the labels and the rules' verdicts
(:func:`seed_metrics`), and the PDC's model at the tone."""
from __future__ import annotations

import math

import numpy as np

from anc_compose.registry import CONTROLLERS
from anc_control.metrics import run_metrics
from anc_suite.study.runs import _dither_variance, _dithered, _plant_of

__all__ = ['seed_metrics', 'model_at_tone', 'model_every', 'model_metrics', 'MODEL_SNAPSHOTS']


def seed_metrics(controller: str, cfg: dict, y_ref, y, u, y_floor, plant=None,
                 impulse=None, resets_in_tail: int = 0, theta_model=None) -> dict:
    """The metrics of one seed of one run, from its arrays (a bag's or :func:`simulate`'s).

    ``y_floor`` is the run's exact floor (:func:`anc_compose.simulate.superposition_floor`).
    The metrics of :func:`anc_control.metrics.run_metrics` (``floor_db`` from that floor), plus:

    - ``attenuation_db_pp``: the paper's measure, peak-to-peak over the last disturbance period
      (:func:`~anc_control.metrics.attenuation_db_pp`);
    - ``diverged_reasons`` (:func:`~anc_control.metrics.diverged_reasons`: non-finite, worse
      than uncontrolled, ``resets_in_tail`` > 0) and ``diverged`` (any reason);
    - ``model_off``: the PDC's final model ``theta_model`` is more than 90° off the true plant
      at the tone (:func:`~anc_control.metrics.model_off`);
    - ``trend_db``, ``trend_db_ci95`` (:func:`~anc_control.metrics.flat_trend`), ``label``
      ('diverged', else 'model off', else :func:`~anc_control.metrics.trend_label`) and
      ``converged`` (label 'converged');
    - ``floor_db_expected`` (the exact floor, = ``floor_db``), ``floor_db_linearised`` (the
      analytic floor: sensor noise plus the dither variance through the plant's linear u→y
      impulse response), ``floor_margin_db`` and its interval (by how much the run beats its
      exact floor, :func:`~anc_control.metrics.floor_margin`), ``beats_floor`` (beyond the
      interval: a bug, never a result);
    - ``u_saturated_fraction`` (tail samples with u on an actuator limit).
    """
    from anc_control.metrics import (
        attenuation_db_pp,
        diverged_reasons,
        expected_floor_db,
        flat_trend,
        floor_margin,
        model_off,
        running_attenuation_db,
        tail,
        trend_label,
    )

    plant = plant if plant is not None else _plant_of(cfg)
    n = int(np.asarray(y).size)
    m = run_metrics(y_ref, y, y_floor, plant.dt, plant.period_samples)
    m['attenuation_db_pp'] = attenuation_db_pp(y_ref, y, plant.period_samples)
    window = max(int(plant.period_samples) * 4, n // 100, 1)
    centres, db = running_attenuation_db(y_ref, y, window)
    phase = None
    entry = CONTROLLERS.get(controller)
    if entry is not None and entry.loop_model and theta_model is not None:
        m.update(model_at_tone(cfg, plant, theta_model))
        phase = m['model_phase_error_deg_at_tone']
    m['resets_in_tail'] = int(resets_in_tail)
    m['diverged_reasons'] = diverged_reasons(y_ref, y, u, resets_in_tail=int(resets_in_tail))
    m['diverged'] = bool(m['diverged_reasons'])
    m['model_off'] = model_off(phase)
    m['trend_db'], m['trend_db_ci95'] = flat_trend(centres, db, n)
    m['label'] = ('diverged' if m['diverged'] else 'model off' if m['model_off']
                  else trend_label(m['trend_db_ci95']))
    m['converged'] = m['label'] == 'converged'
    m['floor_db_expected'] = m['floor_db']
    h = impulse if impulse is not None else _impulse(plant, n)
    var = _dither_variance(cfg, controller) if _dithered(controller) else 0.0
    m['floor_db_linearised'] = expected_floor_db(y_ref, h, var, float(plant.params['noise_std']))
    m['floor_margin_db'], m['floor_margin_ci95'] = floor_margin(y, y_floor, plant.period_samples)
    m['beats_floor'] = bool(not m['diverged'] and m['floor_margin_ci95'][0] > 0.0)
    ut = tail(u)
    lim = min(abs(float(plant.params['u_min'])), abs(float(plant.params['u_max'])))
    m['u_saturated_fraction'] = float(np.mean(np.abs(ut) >= lim * (1 - 1e-12))) if ut.size else 0.0
    return m


#: seed 1's PDC models are kept at this many evenly spaced points of the run
#: (``model_at_tone_history``)
MODEL_SNAPSHOTS = 5


def model_every(samples: int) -> int:
    """The spacing of seed 1's model snapshots in a run of ``samples`` samples."""
    return max(1, samples // MODEL_SNAPSHOTS)


def model_metrics(cfg: dict, models: list) -> dict:
    """Seed 1's model fields from the snapshots of :func:`_graph_run`: the model at the tone
    at the end of the run and ``model_at_tone_history``."""
    plant = _plant_of(cfg)
    final = next(th for k, th in models if k == 'final')
    m = model_at_tone(cfg, plant, final)
    m['model_at_tone_history'] = [[k, *model_at_tone(cfg, plant, th).values()]
                                  for k, th in models if k != 'final']
    return m


def model_at_tone(cfg: dict, plant, theta) -> dict:
    """The final plant model of the run's controller (one whose loop runs on it, the PDC)
    against the true plant at the disturbance frequency: ``model_gain_ratio_at_tone``
    (|Ĝ| / |G|) and ``model_phase_error_deg_at_tone``."""
    from anc_control.metrics import model_error_at

    pdc = cfg.get(cfg['controller'], {})
    f = float(plant.params['disturbance_frequency_hz'])
    if theta is None:
        ratio, phase = math.nan, math.nan
    else:
        ratio, phase = model_error_at(theta, int(pdc['n']), int(pdc['m']),
                                      complex(plant.frequency_response(f)[0]), f, plant.dt)
    return {'model_gain_ratio_at_tone': ratio, 'model_phase_error_deg_at_tone': phase}


def _impulse(plant, n: int) -> np.ndarray:
    return plant.impulse_response(n) if hasattr(plant, 'impulse_response') else np.zeros(n)
