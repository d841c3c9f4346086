"""In-process numerical cases of ``anc bench``: the RLS update and one controller step.

``rls-200`` and its peers are timed interleaved on one seeded stream of 200-parameter regressors.
The controller cases replay *recorded plant data* — a closed-loop run of the experiment's plant
and controller made with :func:`anc_compose.simulate` in the same run — into a fresh controller
built from the same ``config/<experiment>.yaml`` section, and time each ``step``; the replayed
outputs must equal the recorded ones (``replay_max_abs_diff``), which shows the timed controller
did the same work as in the loop.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from anc_bench.config import bench_cases
from anc_bench.timing import summarize, time_interleaved, time_steps

__all__ = ['BenchSettings', 'NumpyNaiveRLS', 'run_rls_group', 'run_controller_case', 'CONTROLLER_CASES']


@dataclass(frozen=True)
class BenchSettings:
    """Sizes of one bench run. ``samples`` timed per case after ``warmup`` untimed ones."""

    quick: bool = False
    samples: int = 3000
    warmup: int = 500
    graph_samples: int = 20000
    pingpong_round_trips: int = 20000
    realtime_s: float = 10.0
    #: the realtime host cases' runs and the references measured with every realtime case (s)
    host_s: float = 60.0
    #: the sound-card cases' control span (s; after the adapter's probe and open-loop spans)
    audio_s: float = 20.0
    reference_s: float = 10.0
    discovery_starts: int = 20
    seed: int = 12345

    @classmethod
    def make(cls, quick: bool) -> BenchSettings:
        if quick:
            return cls(quick=True, samples=300, warmup=100, graph_samples=1000,
                       pingpong_round_trips=2000, realtime_s=2.0, host_s=2.0, audio_s=2.0,
                       reference_s=0.5, discovery_starts=1)
        return cls()


class NumpyNaiveRLS:
    """RLS, eqs (4)–(5), written the obvious numpy way: ``P @ phi``, ``np.outer``, new arrays.

    The ``numpy-naive-rls-200`` peer (and a plain reference for the fast path's tests).
    """

    def __init__(self, n_params: int, delta: float = 1000.0, forgetting: float = 1.0):
        self.n = int(n_params)
        self.forgetting = float(forgetting)
        self.theta = np.zeros(self.n)
        self.P = np.eye(self.n) * float(delta)

    def update(self, phi, y: float) -> float:
        err = y - phi @ self.theta
        pphi = self.P @ phi
        denom = self.forgetting + phi @ pphi
        self.theta = self.theta + pphi * (err / denom)
        self.P = (self.P - np.outer(pphi, pphi) / denom) / self.forgetting
        return err


def rls_data(n: int, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A seeded identification stream: φ ~ N(0, I), y = φᵀθ* + N(0, 0.01²)."""
    rng = np.random.default_rng(seed)
    theta_true = 0.1 * rng.standard_normal(n)
    phis = rng.standard_normal((count, n))
    ys = phis @ theta_true + 0.01 * rng.standard_normal(count)
    return phis, ys


def run_rls_group(s: BenchSettings) -> list[dict]:
    """``rls-200``, ``numpy-naive-rls-200``, ``padasip-rls-200`` on the same data, interleaved."""
    from anc_control.estimators import RLS
    from anc_core import kernels

    n, delta = 200, 1000.0
    phis, ys = rls_data(n, s.warmup + s.samples, s.seed)
    ours = RLS(n, delta=delta)
    naive = NumpyNaiveRLS(n, delta=delta)
    steps: dict[str, Callable[[int], object]] = {
        'rls-200': lambda k: ours.update(phis[k], ys[k]),
        'numpy-naive-rls-200': lambda k: naive.update(phis[k], ys[k])}
    pad = None
    pad_reason = None
    try:
        import padasip
        pad = padasip.filters.FilterRLS(n, mu=1.0, eps=1.0 / delta, w='zeros')
        steps['padasip-rls-200'] = lambda k: pad.adapt(ys[k], phis[k])
    except ImportError as exc:   # a dev dependency (requirements-dev.txt)
        pad_reason = f'padasip not installed ({exc}); pip install -r requirements-dev.txt'
    times = time_interleaved(steps, s.samples, s.warmup)
    scale = max(float(np.abs(naive.theta).max()), 1e-300)
    common = {'n_params': n, 'delta': delta, 'forgetting': 1.0,
              'data': 'seeded N(0, I) regressors, y = phi.theta* + N(0, 0.01^2)'}
    out = [{'name': 'rls-200', **summarize(times['rls-200']), **common,
            'implementation': 'anc_control.estimators.RLS (anc_core.kernels.rls_update: '
                              f'{kernels.active()}, whole symmetric P in place)',
            'theta_max_rel_diff_vs_naive': float(np.abs(ours.theta - naive.theta).max() / scale)},
           {'name': 'numpy-naive-rls-200', **summarize(times['numpy-naive-rls-200']), **common,
            'implementation': 'P @ phi, np.outer, new arrays each sample'}]
    if pad is not None:
        out.append({'name': 'padasip-rls-200', **summarize(times['padasip-rls-200']), **common,
                    'implementation': f'padasip {getattr(padasip, "__version__", "")} FilterRLS'
                                      f'(n=200, mu=1.0, eps=1/delta, w="zeros")'.replace('  ', ' '),
                    'theta_max_rel_diff_vs_naive': float(np.abs(pad.w - naive.theta).max() / scale)})
    else:
        out.append({'name': 'padasip-rls-200', 'us_per_sample': None, 'skipped': pad_reason})
    return out


#: name -> (experiment, controller of the registry, overrides of its config section): the
#: ``controllers`` of ``config/bench.yaml``
CONTROLLER_CASES = {n: (c['experiment'], c['controller'], dict(c.get('section') or {}))
                    for n, c in bench_cases()['controllers'].items()}


def run_controller_case(name: str, s: BenchSettings) -> dict:
    """One controller step including its estimator, replayed on a recorded closed-loop run."""
    experiment, kind, overrides = CONTROLLER_CASES[name]
    from anc_compose.registry import controller
    from anc_compose.simulate import make_controller, resolve_config, simulate

    total = s.warmup + s.samples
    cfg = {'experiment': experiment, 'controller': kind, 'samples': total, kind: dict(overrides)}
    rec = simulate(cfg, with_reference=False)
    section = resolve_config(cfg)[kind]
    ctrl = make_controller(kind, section)
    y, u, dith = rec.y, rec.u, rec.dither
    out = np.empty(total)
    if controller(kind).dither:
        def step(k):
            out[k] = ctrl.step(y[k], u_prev=None if k == 0 else u[k - 1], dither=dith[k])
    else:
        def step(k):
            out[k] = ctrl.step(y[k], u_prev=None if k == 0 else u[k - 1])
    times = time_steps(step, s.samples, s.warmup)
    stats = summarize(times)
    dt = float(rec.dt)
    return {'name': name, **stats, 'experiment': experiment, 'controller': kind,
            'params': {k: v for k, v in section.items()},
            'sample_period_us': dt * 1e6,
            'realtime_factor': dt * 1e6 / stats['us_per_sample'],
            'replay_max_abs_diff': float(np.abs(out - rec.u_cmd).max()),
            'data': f'closed-loop recording of {total} samples (anc_compose.simulate, same run)'}
