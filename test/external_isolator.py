"""A 2-DOF isolator loop written outside the suite, for checking the suite's PDC against it.

Nothing here comes from the suite but the controller under test: the physics (the paper's
Figure 6 isolator, integrated by classical Runge-Kutta with the actuator force held over each
sample), the disturbance, the sensor noise, the dither and their seeds are this file's own. Every seed
runs from rest: both masses still, the disturbance switched on at t = 0, the controller new.

``python test/external_isolator.py --seeds 10`` prints each seed's attenuation of schemes A, B
and C with the shipped ``config/isolator.yaml`` and the paired B − A difference.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]

#: the paper's non-dimensional isolator: masses, stiffnesses, dampers; sample period
M1, M2, K1, K2, B1, B2 = 1.0, 0.2, 1.0, 1.0, 0.1, 0.1
DT = 0.05
#: disturbance force amplitude on m1 and sensor-noise rms (the shipped plant's levels)
FORCE, NOISE = 1.0, 0.05
#: Runge-Kutta steps per sample
SUBSTEPS = 8


def first_mode() -> float:
    """The first undamped natural frequency (rad per time unit), from the mass and stiffness
    matrices."""
    mass = np.diag([M1, M2])
    stiff = np.array([[K1 + K2, -K2], [-K2, K2]])
    return float(np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(mass, stiff)).real)))


def _derivative(x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """x = [x1, v1, x2, v2] per row; the actuator force u acts +u on m2, −u on m1; d on m1."""
    x1, v1, x2, v2 = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    spring = K2 * (x2 - x1) + B2 * (v2 - v1)
    a1 = (-K1 * x1 - B1 * v1 + spring + d - u) / M1
    a2 = (-spring + u) / M2
    return np.stack([v1, a1, v2, a2], axis=1)


def _rk4_sample(x: np.ndarray, u: np.ndarray, force) -> np.ndarray:
    """One sample period of classical Runge-Kutta (:data:`SUBSTEPS` steps) from state rows
    ``x`` with u held; ``force(tau)`` is the disturbance at time ``tau`` into the sample."""
    h = DT / SUBSTEPS
    for j in range(SUBSTEPS):
        t0 = j * h
        d0, dm, d1 = force(t0), force(t0 + h / 2), force(t0 + h)
        s1 = _derivative(x, u, d0)
        s2 = _derivative(x + h / 2 * s1, u, dm)
        s3 = _derivative(x + h / 2 * s2, u, dm)
        s4 = _derivative(x + h * s3, u, d1)
        x = x + h / 6 * (s1 + 2 * s2 + 2 * s3 + s4)
    return x


def sample_map() -> tuple[np.ndarray, ...]:
    """The Runge-Kutta sample map of the (linear) isolator, x(k+1) = Φ x(k) + Γ u(k) +
    Σ sin(ω k T) + Κ cos(ω k T), found by running :func:`_rk4_sample` on unit inputs: the
    force sin(ω (kT + τ)) = sin(ωkT) cos(ωτ) + cos(ωkT) sin(ωτ)."""
    w = first_mode()
    zero = np.zeros(1)
    phi = np.stack([_rk4_sample(np.eye(4)[i:i + 1], zero, lambda t: 0.0)[0] for i in range(4)],
                   axis=1)
    x0 = np.zeros((1, 4))
    gamma = _rk4_sample(x0, np.ones(1), lambda t: 0.0)[0]
    sigma = _rk4_sample(x0, zero, lambda t: FORCE * math.cos(w * t))[0]
    kappa = _rk4_sample(x0, zero, lambda t: FORCE * math.sin(w * t))[0]
    return phi, gamma, sigma, kappa


def run(controllers: list, samples: int, noise_seeds: list[int]) -> np.ndarray:
    """Run one isolator per controller (None: uncontrolled) side by side for ``samples``
    samples from rest; returns y, shape (len(controllers), samples). Controller i's
    step(y) → u, held over the next sample."""
    count = len(controllers)
    w = first_mode()
    phi, gamma, sigma, kappa = sample_map()
    x = np.zeros((count, 4))
    noise = [np.random.default_rng(s) for s in noise_seeds]
    u = np.zeros(count)
    out = np.empty((count, samples))
    for k in range(samples):
        for i in range(count):
            y = x[i, 2] + NOISE * noise[i].standard_normal()
            out[i, k] = y
            u[i] = 0.0 if controllers[i] is None else controllers[i](y)
        x = x @ phi.T + np.outer(u, gamma) + (math.sin(w * k * DT) * sigma
                                               + math.cos(w * k * DT) * kappa)
    return out


def shipped(section: str) -> dict:
    """The ``ros__parameters`` of one node section of the shipped ``config/isolator.yaml``."""
    doc = yaml.safe_load((ROOT / 'config' / 'isolator.yaml').read_text())
    return dict(doc[f'/**/{section}']['ros__parameters'])


def pdc_step(scheme: str, dither_seed: int):
    """The suite's PDC core with the shipped settings and ``scheme``, fed this file's dither
    (the shipped dither node's level and distribution, drawn from this file's generator)."""
    from anc_compose.simulate import make_controller

    params = shipped('pdc')
    params.update(scheme=scheme)
    core = make_controller('pdc', params)
    dither = shipped('dither')
    assert dither['distribution'] == 'uniform'
    amp = float(dither['amplitude'])
    rng = np.random.default_rng(dither_seed)
    return lambda y: core.step(y, dither=amp * (2.0 * rng.random() - 1.0))


def attenuation_db(y_open: np.ndarray, y: np.ndarray, fraction: float = 0.1) -> float:
    """20·log10 of the rms ratio over the final ``fraction`` of the run."""
    n = int(y.size * fraction)
    return float(20.0 * np.log10(np.std(y_open[-n:]) / np.std(y[-n:])))


def study(seeds: int, samples: int, schemes=('A', 'B')) -> dict:
    """``{scheme: [dB per seed]}``: seed s (0-based) uses noise seed 9100 + s for every plant
    of the seed and dither seed 9200 + s for every controller."""
    out: dict = {s: [] for s in schemes}
    for s in range(seeds):
        ctrls = [None] + [pdc_step(sc, 9200 + s) for sc in schemes]
        y = run(ctrls, samples, [9100 + s] * len(ctrls))
        for i, sc in enumerate(schemes, start=1):
            db = attenuation_db(y[0], y[i]) if np.isfinite(y[i]).all() else math.nan
            out[sc].append(db)
    return out


def paired_difference(a, b) -> tuple[float, float, float]:
    """Mean of b − a over the paired seeds and its 95 % Student-t interval (lo, hi)."""
    from scipy import stats

    diff = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    half = stats.t.ppf(0.975, diff.size - 1) * diff.std(ddof=1) / math.sqrt(diff.size)
    return float(diff.mean()), float(diff.mean() - half), float(diff.mean() + half)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--samples', type=int, default=20000)
    args = ap.parse_args()
    res = study(args.seeds, args.samples, ('A', 'B', 'C'))
    for sc, dbs in res.items():
        print(f'scheme {sc}: ' + ' '.join(f'{v:.1f}' for v in dbs) +
              f'  mean {np.mean(dbs):.2f} dB')
    mean, lo, hi = paired_difference(res['A'], res['B'])
    print(f'B - A: {mean:+.2f} dB [{lo:+.2f}, {hi:+.2f}] over {len(res["A"])} seeds')


if __name__ == '__main__':
    main()
