"""The feedback IMC-FxLMS of the parameter files over N seeds, paired with the STR on the same
plant seeds: the figures of docs/results.md ("Feedback IMC-FxLMS").

    python scripts/imc_seeds.py --seeds 10 --samples 20000

Seed i (1 … N) shifts the plant's seed and the controller's own dither seed of the file by
i − 1, as the study's seed rule does; a diverged run is counted, never averaged.
"""
from __future__ import annotations

import argparse
import sys

from anc_compose.experiment import EXPERIMENTS, load_experiment
from anc_compose.registry import CONTROLLERS
from anc_compose.simulate import simulate
from anc_control.metrics import is_diverged
from anc_control.stats import mean_ci, paired_difference


def run(experiment: str, controller: str, seed: int, samples: int) -> dict:
    cfg = load_experiment(experiment)
    plant_seed = int(cfg['plant'].get('seed', 0)) + seed - 1
    over = {'plant': {'seed': plant_seed}}
    if 'seed' in cfg.get(controller, {}):
        over[controller] = {'seed': int(cfg[controller]['seed']) + seed - 1}
    res = simulate({'experiment': experiment, 'controller': controller, 'samples': samples,
                    **over})
    return {**res.metrics, 'diverged': bool(is_diverged(res.y_uncontrolled, res.y, res.u))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, default=10)
    p.add_argument('--samples', type=int, default=20000)
    p.add_argument('--controller', default='imc', choices=tuple(CONTROLLERS))
    p.add_argument('--baseline', default='str', choices=tuple(CONTROLLERS),
                   help='paired against this controller on the same plant seeds')
    p.add_argument('experiments', nargs='*', default=list(EXPERIMENTS))
    args = p.parse_args(argv)
    if args.seeds < 2 or args.samples < 100:
        print('imc_seeds: --seeds must be >= 2 and --samples >= 100', file=sys.stderr)
        return 2
    for e in args.experiments:
        a, b = args.controller, args.baseline
        m = {c: [run(e, c, s, args.samples) for s in range(1, args.seeds + 1)] for c in (a, b)}
        ok = [i for i in range(args.seeds) if not (m[a][i]['diverged'] or m[b][i]['diverged'])]
        mine = [m[a][i]['attenuation_db'] for i in range(args.seeds) if not m[a][i]['diverged']]
        mean, ci = mean_ci(mine)
        diff = paired_difference([m[a][i]['attenuation_db'] for i in ok],
                                 [m[b][i]['attenuation_db'] for i in ok])
        print(f"{e}: {a} {mean:.1f} dB [{ci[0]:.1f}, {ci[1]:.1f}] over {len(mine)} seeds "
              f"(diverged {args.seeds - len(mine)}); {a} - {b} {diff['mean_db']:+.1f} dB "
              f"[{diff['ci95'][0]:+.1f}, {diff['ci95'][1]:+.1f}] over {len(ok)} paired seeds")
    return 0


if __name__ == '__main__':
    sys.exit(main())
