"""The study at twice its length: every row of :data:`anc_suite.study.runs.RUNS`, ten seeds with
the study's seed rule (plant, dither node and controller cores shifted together), from rest, in
process — no row may have a diverged seed (issue 24's acceptance: 0 diverged at the study's
length, which ``anc study`` reports, and at twice it, which only this test runs)."""
from concurrent.futures import ProcessPoolExecutor

import pytest

from anc_suite.study import runs, seeds


@pytest.mark.slow
def test_no_row_of_the_study_diverges_at_twice_its_length():
    samples = {plant: 2 * n for plant, n in runs.SAMPLES.items()}
    jobs = [{'plant': plant, 'samples': samples[plant], 'seed': seed,
             'runs': seeds.seed_runs(plant, runs.RUNS, seed)}
            for plant in dict.fromkeys(s.plant for s in runs.RUNS)
            for seed in range(runs.DEFAULT_SEEDS)]
    with ProcessPoolExecutor(2) as pool:
        items = [item for group in pool.map(seeds.run_seed_group, jobs) for item in group]
    by_run: dict[str, list] = {}
    for item in items:
        by_run.setdefault(item['key'], []).append(item)
    assert set(by_run) == {s.id for s in runs.RUNS}
    lines, diverged = [], {}
    for key, group in by_run.items():
        assert len(group) == runs.DEFAULT_SEEDS
        bad = sorted(it['seed'] + 1 for it in group if it['metrics']['diverged'])
        if bad:
            diverged[key] = {it['seed'] + 1: it['metrics']['diverged_reasons']
                             for it in group if it['metrics']['diverged']}
        dbs = [it['metrics']['attenuation_db'] for it in group]
        lines.append(f'{key:32s} {len(bad)}/{len(group)} diverged  '
                     f'dB {min(dbs):6.1f} … {max(dbs):6.1f}')
    print('\n'.join(['', f'the study at twice its length ({samples})', *lines]))
    assert not diverged, diverged
