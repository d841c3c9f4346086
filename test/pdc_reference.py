"""A deterministic closed loop for the PDC core's reference trajectories.

``test/data/pdc_reference.npz`` holds u(k), the final plant-model estimate and the final
controller weights of :func:`closed_loop` for every configuration in :data:`CASES`, recorded
with the PDC implementation that preceded its rebuild from the ``anc_control.fir`` blocks
(git 907ed7e). ``test_pdc.py::TestBlocksEqualReference`` replays the loop with the current core.
Regenerate only on purpose: ``python test/pdc_reference.py`` (it overwrites the file).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).resolve().parent / 'data' / 'pdc_reference.npz'
SAMPLES = 3000

_SMALL = dict(n=4, m=4, fir_length=24, dither_amplitude=1.0, seed=3, u_min=-50.0, u_max=50.0)

#: name → PDC keyword arguments
CASES = {
    'equation_error-online-A': dict(_SMALL, regressor='equation_error', scheme='A', eta=3e-6),
    'equation_error-online-B': dict(_SMALL, regressor='equation_error', scheme='B', eta=3e-6),
    'equation_error-online-C': dict(_SMALL, regressor='equation_error', scheme='C', eta=3e-6),
    'equation_error-offline-C': dict(_SMALL, regressor='equation_error', scheme='C',
                                     tuning='offline', loop_gain=0.5),
    'prewhitened-online-B-polezero': dict(_SMALL, scheme='B', eta=3e-6, notch_radius=0.9),
    'prewhitened-online-A-fir': dict(_SMALL, scheme='A', eta=3e-6),
    'prewhitened-offline-C': dict(_SMALL, scheme='C', tuning='offline', loop_gain=0.1),
    # adapt_after = ℓ − 1: the normalised FxLMS now waits for a full x̄ line, so this case was
    # re-recorded with the implementation of 907ed7e holding it for as long (0.5.0)
    'prewhitened-online-B-normalized': dict(_SMALL, scheme='B', eta=0.001, normalized=True,
                                            notch_radius=0.9, adapt_after=23),
    'prewhitened-ar-residual-C': dict(_SMALL, scheme='C', eta=3e-6, noise_model='ar',
                                      noise_order=4, noise_input='residual'),
    'output_error-online-B': dict(_SMALL, regressor='output_error', scheme='B', eta=3e-7,
                                  adapt_after=1500),
}


def plant_coefficients() -> tuple[np.ndarray, np.ndarray]:
    """A lightly damped 4th-order ARX plant (two modes), one-sample delay:
    ``y(k) = Σ a_i y(k−i) + Σ b_j u(k−j)``."""
    poles = [0.97 * np.exp(1j * 0.3), 0.95 * np.exp(1j * 0.9)]
    A = np.real(np.poly(poles + [p.conjugate() for p in poles]))
    return -A[1:], np.array([0.2, 0.1, -0.05, 0.02])


def closed_loop(params: dict, samples: int = SAMPLES) -> dict:
    """Run the PDC on the test plant with a tone (0.3 rad/sample) plus noise; two bad samples
    (NaN at 1000, 1e30 at 1500). Returns ``u``, ``theta``, ``weights``, ``d_hat``."""
    from anc_control.pdc import PlantDisturbanceCanceler

    a, b = plant_coefficients()
    rng = np.random.default_rng(11)
    pdc = PlantDisturbanceCanceler(**params)
    yh = np.zeros(a.size)
    uh = np.zeros(b.size)
    out_u = np.empty(samples)
    out_d = np.empty(samples)
    u_prev = 0.0
    for k in range(samples):
        yp = float(np.dot(a, yh) + np.dot(b, uh))
        d = 3.0 * math.sin(0.3 * k) + 0.05 * rng.standard_normal()
        y = yp + d
        yh = np.roll(yh, 1)
        yh[0] = yp
        meas = math.nan if k == 1000 else (1e30 if k == 1500 else y)
        u = pdc.step(meas, u_prev=u_prev)
        out_u[k] = u
        out_d[k] = pdc.d_hat
        uh = np.roll(uh, 1)
        uh[0] = u
        u_prev = u
    return {'u': out_u, 'd_hat': out_d, 'theta': pdc.theta, 'weights': pdc.weights}


def write_reference(path: Path = REFERENCE) -> None:
    arrays = {}
    for name, params in CASES.items():
        for key, value in closed_loop(params).items():
            arrays[f'{name}/{key}'] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


if __name__ == '__main__':
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    write_reference()
    print(f'wrote {REFERENCE}')
