"""In-process run of a multichannel plant (K actuators × M sensors) under a multichannel
controller, no ROS: the loop of :mod:`anc_compose.simulate` with vectors.

* k = 0: ``y(0) = plant.reset(seed)`` (M values);
* each k: ``u(k) = controller.step(y(k), x(k))`` (K values; the controller's own dithers), the
  plant applies it and yields ``y(k+1)``.

Every run is paired with an uncontrolled one (u ≡ 0, same seeds: the plant's d + noise, which
is what the twin plant would give bit for bit). A *monitor* plant — other
microphones in the same room: the secondary paths from the same K actuators and the primary
path from the same source to G other points — is driven with the same applied u, so its output
shows what the control does away from the error sensors (the zone of quiet).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from anc_compose.simulate import make_controller
from anc_control.blas import single_blas_thread
from anc_control.metrics import attenuation_db, is_diverged
from anc_plants.multichannel import MultichannelFirPlant

__all__ = ['MultichannelResult', 'simulate_multichannel']


@dataclass
class MultichannelResult:
    """Arrays of one run, (samples, channels) each, and its figures."""

    y: np.ndarray                   # the controlled sensors (N, M)
    y_uncontrolled: np.ndarray      # the same with u ≡ 0 (N, M)
    u: np.ndarray                   # the applied actuation (N, K)
    x: np.ndarray                   # the reference (N,)
    attenuation_db: np.ndarray      # per sensor, over the final 10 % (M,)
    attenuation_overall_db: float   # the sum of the sensors' powers, final 10 %
    diverged: bool                  # any sensor diverged (metrics.is_diverged) or u not finite
    monitor: np.ndarray | None = None                # the monitor microphones, controlled
    monitor_uncontrolled: np.ndarray | None = None
    monitor_attenuation_db: np.ndarray | None = None  # per monitor microphone (G,)
    diagnostics: dict = field(default_factory=dict)


def _power_db(ref: np.ndarray, got: np.ndarray, fraction: float) -> float:
    n = max(1, int(round(ref.shape[0] * fraction)))
    p_ref = float(np.sum(ref[-n:] ** 2))
    p_got = float(np.sum(got[-n:] ** 2))
    if not (math.isfinite(p_got) and p_got > 0.0):
        return math.nan if not math.isfinite(p_got) else math.inf
    return 10.0 * math.log10(p_ref / p_got)


def _multichannel_plant(params: dict, what: str) -> MultichannelFirPlant:
    from anc_plants import make_plant

    p = make_plant(params.pop('plant', 'fir'), **params)
    if not isinstance(p, MultichannelFirPlant):
        raise ValueError(f'{what}: not a multichannel plant (secondary_path of shape (M, K, L), '
                         f'or secondary_ss with K inputs and M outputs)')
    return p


def simulate_multichannel(plant: dict, controller: dict, samples: int, seed: int = 0,
                          monitor: dict | None = None,
                          fraction: float = 0.1) -> MultichannelResult:
    """Run ``plant`` (keyword parameters of ``make_plant('fir', …)`` with S of shape (M, K, L);
    ``plant: 'lti'`` in it for the state-space plant)
    under ``make_controller('fxlms', controller)`` for ``samples`` samples; the plant's and the
    controller's seeds are ``seed`` (and ``seed`` + 1 for the controller's dithers: plant and
    dither seeds varied together). ``monitor``: ``secondary_path``/``primary_path`` of G other
    microphones (G, K, L) and (G, L), run with the plant's other parameters and no sensor noise."""
    samples = int(samples)
    if samples < 10:
        raise ValueError(f'samples must be >= 10, got {samples}')
    p = _multichannel_plant({**plant, 'seed': seed}, 'plant')
    M, K = p.sensors, p.actuators
    ctl = make_controller('fxlms', {**controller, 'sensors': M, 'actuators': K,
                                    'seed': seed + 1})
    mon = None
    if monitor is not None:
        mon = _multichannel_plant({**plant, **monitor, 'seed': seed, 'noise_std': 0.0}, 'monitor')
        if mon.actuators != K:
            raise ValueError(f'monitor: its secondary paths must start at the {K} actuators, '
                             f'got {mon.actuators}')
    Y = np.zeros((samples, M))
    Y0 = np.zeros((samples, M))
    U = np.zeros((samples, K))
    X = np.zeros(samples)
    G = mon.sensors if mon is not None else 0
    Ym = np.zeros((samples, G))
    Ym0 = np.zeros((samples, G))
    with single_blas_thread():
        y = p.reset()
        if mon is not None:
            Ym[0] = mon.reset()
            Ym0[0] = mon.d + mon.noise
        for k in range(samples):
            # the uncontrolled twin's output is d + noise exactly (its u-response is 0.0)
            Y[k], Y0[k], X[k] = y, p.d + p.noise, p.x
            u = ctl.step(y, x=p.x)
            if k + 1 < samples:
                y = p.step(u)
                if mon is not None:
                    Ym[k + 1] = mon.step(p.u_applied)
                    Ym0[k + 1] = mon.d + mon.noise
            U[k] = p.u_applied if k + 1 < samples else u
    att = np.array([attenuation_db(Y0[:, m], Y[:, m], fraction) for m in range(M)])
    diverged = bool(not np.isfinite(U).all()
                    or any(is_diverged(Y0[:, m], Y[:, m], fraction=fraction) for m in range(M)))
    out = MultichannelResult(y=Y, y_uncontrolled=Y0, u=U, x=X, attenuation_db=att,
                             attenuation_overall_db=_power_db(Y0, Y, fraction),
                             diverged=diverged, diagnostics=ctl.diagnostics())
    if mon is not None:
        out.monitor, out.monitor_uncontrolled = Ym, Ym0
        out.monitor_attenuation_db = np.array(
            [attenuation_db(Ym0[:, g], Ym[:, g], fraction) for g in range(G)])
    return out
