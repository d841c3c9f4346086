"""The offline secondary-path model of an experiment for the IMC controller's
``secondary_model: given``: the plant of ``config/<experiment>.yaml`` run open loop with its
disturbance off and a uniform white actuation (the identification a rig does before it
controls), and the least-squares ARX fit (:func:`anc_control.feedforward.fit_arx`) of the record.

    python scripts/imc_secondary_path.py isolator --n 4 --m 4 --amplitude 1 --samples 20000

prints the ``model_n``, ``model_m`` and ``model_theta`` lines of the ``imc`` section, and the
model's and the plant's response at the disturbance frequency. ``--true`` prints the plant's own
discrete transfer function instead of a fit (a model as exact as a measured transfer function):
the fit of a lightly damped plant whose tone sits far below the sampling rate (the isolator) is
poor at the tone, and IMC needs the model's gain there within a factor of two.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from anc_compose.experiment import load_experiment
from anc_compose.registry import SECTIONS
from anc_control.armax import arx_frequency_response
from anc_control.feedforward import fit_arx


def secondary_path(experiment: str, n: int, m: int, amplitude: float, samples: int,
                   seed: int = 3) -> np.ndarray:
    """θ = [a_1..a_n, b_1..b_m] fitted to ``samples`` of the experiment's plant driven by
    U(±amplitude) (generator seed ``seed``) with the disturbance off (its sensor noise on)."""
    cfg = load_experiment(experiment)['plant']
    plant = SECTIONS['plant'].make_core({**cfg, 'disturbance_amplitude': 0.0})
    u = np.random.default_rng(seed).uniform(-amplitude, amplitude, samples)
    y = np.empty(samples)
    y[0] = plant.reset(cfg.get('seed', 0))
    for k in range(samples - 1):
        y[k + 1] = plant.step(float(u[k]))
    return fit_arx(u, y, n, m)


def true_path(experiment: str) -> tuple[np.ndarray, int, int]:
    """(θ, n, m) of the experiment's plant's own u → y transfer function."""
    plant = SECTIONS['plant'].make_core(load_experiment(experiment)['plant'])
    num, den = (np.atleast_1d(np.asarray(v, dtype=float)) for v in plant.transfer_function())
    num, den = num / den[0], den / den[0]
    b = num[1:] if num.size == den.size else num
    return np.r_[-den[1:], b], den.size - 1, b.size


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('experiment')
    p.add_argument('--n', type=int, default=4)
    p.add_argument('--m', type=int, default=4)
    p.add_argument('--amplitude', type=float, default=1.0)
    p.add_argument('--samples', type=int, default=20000)
    p.add_argument('--true', action='store_true', help="the plant's own transfer function")
    args = p.parse_args(argv)
    try:
        if args.true:
            th, args.n, args.m = true_path(args.experiment)
        else:
            th = secondary_path(args.experiment, args.n, args.m, args.amplitude, args.samples)
    except (ValueError, FileNotFoundError) as exc:
        print(f'imc_secondary_path: {exc}', file=sys.stderr)
        return 2
    plant = SECTIONS['plant'].make_core(load_experiment(args.experiment)['plant'])
    f = plant.params['disturbance_frequency_hz']
    model = arx_frequency_response(th, args.n, args.m, 2 * np.pi * f * plant.dt)
    true = plant.frequency_response([f])[0]
    print(f'    # at the tone ({f:g} Hz): model {abs(model):.4g} at {np.degrees(np.angle(model)):.1f} deg, '
          f'plant {abs(true):.4g} at {np.degrees(np.angle(true)):.1f} deg')
    print(f'    model_n: {args.n}\n    model_m: {args.m}')
    print('    model_theta: [' + ', '.join(f'{v:.10g}' for v in th) + ']')
    return 0


if __name__ == '__main__':
    sys.exit(main())
