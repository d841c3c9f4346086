"""The runs of ``anc study``: the paper's comparison as a table of runs (:data:`RUNS`: the paper's
runs of ``config/study.yaml``, then per plant a run of every controller of the registry with
``study_row``), each plant's study length and units, the configuration of a run and of its
seeds (:func:`_overrides`, :func:`_config`), and the rules the study judges by (diverged,
converged, floor, verdict).

Seed 1 of every run goes through the node graph (:mod:`~anc_suite.study.graph_runs`), the other
seeds in-process (:mod:`~anc_suite.study.seeds`); :mod:`~anc_suite.study.measures` measures a
seed and :mod:`~anc_suite.study.aggregate` makes the rows.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from anc_compose.experiment import EXPERIMENTS, config_dir, load_experiment
from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_compose.simulate import resolve_config
from anc_plants import plant_class

__all__ = ['RUNS', 'RunSpec', 'load_runs', 'SAMPLES', 'QUICK_SAMPLES', 'DEFAULT_SEEDS', 'SCENARIO_SEEDS',
           'DIVERGED_RULE', 'CONVERGED_RULE', 'FLOOR_RULE', 'VERDICT_RULE']


@dataclass(frozen=True)
class RunSpec:
    """One row of the study."""

    id: str
    plant: str             # an experiment (a plant of the registry)
    controller: str        # a controller of the registry
    architecture: str      # the paper's figure of the architecture: fig1 … fig5, or what it is
    paper_db: float | None  # None: a row beyond the paper
    overrides: dict = field(default_factory=dict)
    paper_pp: tuple | None = None      # (initial, final) peak-to-peak the paper reports
    #: the paper's dB is a ratio of peak-to-peak amplitudes (verified against its amplitudes):
    #: the comparison to the paper then uses our peak-to-peak measure
    paper_pp_ratio: bool = False
    paper_note: str = ''

    def __post_init__(self):
        if self.plant not in EXPERIMENTS or self.controller not in CONTROLLERS:
            raise ValueError(f'{self.id}: plant must be one of {EXPERIMENTS} and controller one '
                             f'of {tuple(CONTROLLERS)}, got {self.plant!r}, {self.controller!r}')

    @property
    def slug(self) -> str:
        return self.id.replace('/', '-')


def _pdc(tuning: str, scheme: str) -> dict:
    return {'pdc': {'tuning': tuning, 'scheme': scheme}}


#: the keys of a run in ``config/study.yaml``: required, then optional
_RUN_KEYS = ('id', 'plant', 'controller', 'architecture', 'paper_db', 'paper_figure')
_RUN_OPTIONAL = ('overrides', 'paper_pp', 'paper_pp_ratio', 'paper_note')


def _run_spec(entry, path) -> tuple[RunSpec, int]:
    """One run of the runs file and its paper figure; ValueError names the file and the run."""
    if not isinstance(entry, dict):
        raise ValueError(f'{path}: every run must be a mapping, got {entry!r}')
    name = entry.get('id', '?')
    unknown = sorted(set(entry) - set(_RUN_KEYS) - set(_RUN_OPTIONAL))
    missing = [k for k in _RUN_KEYS if k not in entry]
    if unknown or missing:
        raise ValueError(f'{path}: run {name!r}: ' + '; '.join(
            ([f'unknown keys {unknown}'] if unknown else [])
            + ([f'missing keys {missing}'] if missing else [])))
    pp = entry.get('paper_pp')
    if pp is not None and not (isinstance(pp, list) and len(pp) == 2):
        raise ValueError(f'{path}: run {name!r}: paper_pp must be [initial, final], got {pp!r}')
    note = str(entry.get('paper_note', ''))
    if note and pp is not None:
        try:
            note = note.format(pp_db=20 * math.log10(pp[0] / pp[1]))
        except (KeyError, IndexError, ValueError, TypeError, ZeroDivisionError) as exc:
            raise ValueError(f'{path}: run {name!r}: paper_note and paper_pp: {exc!r} (the note '
                             f'may use {{pp_db}}, the dB that paper_pp implies)') from None
    try:
        spec = RunSpec(str(entry['id']), entry['plant'], entry['controller'],
                       str(entry['architecture']), float(entry['paper_db']),
                       dict(entry.get('overrides') or {}),
                       paper_pp=tuple(float(v) for v in pp) if pp is not None else None,
                       paper_pp_ratio=bool(entry.get('paper_pp_ratio', False)), paper_note=note)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{path}: run {name!r}: {exc}') from None
    return spec, int(entry['paper_figure'])


def load_runs(path=None) -> tuple[tuple[RunSpec, ...], dict]:
    """The study's runs and the paper's figure of each: the paper's runs of ``path`` (default
    ``config/study.yaml``), each plant's followed by one run of every controller of the registry
    with ``study_row`` (beyond the paper)."""
    import yaml

    path = path or config_dir() / 'study.yaml'
    with open(path, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh)
    if not isinstance(doc, dict) or not isinstance(doc.get('runs'), list):
        raise ValueError(f'{path}: must hold a list `runs`')
    paper = [_run_spec(e, path) for e in doc['runs']]
    ids = [s.id for s, _ in paper]
    if len(set(ids)) != len(ids):
        raise ValueError(f'{path}: run ids must be unique, got {ids}')
    beyond = [c for c in CONTROLLERS.values() if c.study_row]
    out: list[RunSpec] = []
    for plant in EXPERIMENTS:
        out += [s for s, _ in paper if s.plant == plant]
        out += [RunSpec(f'{plant}/{c.name}', plant, c.name, f'{c.name} (beyond the paper)', None)
                for c in beyond]
    return tuple(out), {s.id: fig for s, fig in paper}


#: the runs of the comparison, in the paper's order, each plant's rows beyond the paper last;
#: and the paper's figure number of each run's time response (none for a row beyond the paper)
RUNS, PAPER_FIGURE = load_runs()


#: units of y and u of each experiment (its plant class's ``y_unit``, ``u_unit``)
UNITS = {p: (plant_class(p).y_unit, plant_class(p).u_unit) for p in EXPERIMENTS}


def _time_unit(plant: str) -> str:
    """The time unit of a plant's figures (the isolator of the paper is non-dimensional)."""
    return plant_class(plant).time_unit


#: samples of each plant in the full and in the quick study (its plant class's
#: ``study_samples`` and ``quick_samples``)
def _length(plant: str, attr: str) -> int:
    n = getattr(plant_class(plant), attr)
    if n is None:
        raise ValueError(f'experiment {plant!r}: its plant class sets no {attr}')
    return int(n)


SAMPLES = {p: _length(p, 'study_samples') for p in EXPERIMENTS}


QUICK_SAMPLES = {p: _length(p, 'quick_samples') for p in EXPERIMENTS}


def _section_seed(base: dict, out: dict, section: str) -> int | None:
    """The seed a run's ``section`` has before the seed shift: the override's, the file's, else
    the section's default (None: the section has no seed, or draws from OS entropy)."""
    if 'seed' in out.get(section, {}):
        return out[section]['seed']
    if 'seed' in base.get(section, {}):
        return base[section]['seed']
    schema = SECTIONS[section].node_schema(base.get(section, {}))
    return schema['seed'].default if 'seed' in schema else None


def _overrides(plant: str, overrides: dict, seed_offset: int) -> dict:
    """Node-section overrides of one run, seed ``seed_offset`` (0-based) of ``--seeds``: every
    seed of the run shifted together by the offset — the plant's (its disturbance and noise),
    the dither node's, and each controller core's own (the PDC's internal dither and its
    offline second dither, the FxLMS's) — so that the seeds of a multi-seed figure are
    independent draws of everything random in the loop, not one dither draw repeated."""
    out = {section: dict(values) for section, values in overrides.items()}
    if seed_offset:
        base = load_experiment(plant)
        for section in ('plant', 'dither', *CONTROLLERS):
            seed = _section_seed(base, out, section)
            if seed is not None:
                out.setdefault(section, {})['seed'] = int(seed) + int(seed_offset)
    return out


def _config(plant: str, controller: str, samples: int, overrides: dict) -> dict:
    """The resolved configuration of a run (what :func:`anc_compose.simulate` would run)."""
    return resolve_config({'experiment': plant, 'controller': controller, 'samples': samples,
                           **overrides})


def _plant_of(cfg: dict):
    return SECTIONS['plant'].make_core(cfg['plant'])


def _dithered(controller: str) -> bool:
    """The controller takes the dither (its floor run is driven by it)."""
    return controller in CONTROLLERS and CONTROLLERS[controller].dither


def _dither_variance(cfg: dict, controller: str) -> float:
    """The variance of the dither the controller applies: its own (``dither_source:
    internal``, ``dither_amplitude``) or the dither node's."""
    from anc_compose.simulate import make_dither
    own = cfg.get(controller, {})
    if own.get('dither_source') == 'internal':
        amplitude = float(own.get('dither_amplitude', 0.0))
        if not amplitude > 0.0:
            return 0.0
        return make_dither({'amplitude': amplitude,
                            'distribution': own.get('dither_distribution', 'uniform')}).variance()
    return make_dither(cfg.get('dither', {})).variance()


DEFAULT_SEEDS = 10
#: seeds per row of the scenario study (``anc study --scenarios``, ``make scenarios``)
SCENARIO_SEEDS = 10


DIVERGED_RULE = ('a run has diverged if any y or u sample is non-finite, or its output RMS over the '
                 'final 10 % is at or above the uncontrolled run\'s (attenuation <= 0 dB), or its '
                 'controller restarted its FIR or its plant model during that final 10 %; a '
                 'diverged run is counted, never averaged into a dB figure (actuator saturation alone '
                 'is not divergence: the STR on its ±10 limits still attenuates). Model off: (PDC) the '
                 'final plant model is more than 90 deg off the true plant at the disturbance tone; '
                 'such a run is labelled model off, never converged, and counted (model off k/N), but '
                 'its attenuation is what the controller holds and is averaged (near the loop\'s fixed '
                 'point the FxLMS step does not depend on the model\'s phase: '
                 'anc_control.metrics.diverged_reasons)')


CONVERGED_RULE = ('the least-squares line through a run\'s running attenuation (windows of >= 4 '
                  'disturbance periods) over the second half of the run, and the 95 % interval of its '
                  'change across that half: converged = the interval lies inside ±1 dB (an equivalence '
                  'test); still improving = wholly above +1 dB; falling = wholly below -1 dB; otherwise '
                  'undetermined; a diverged run is labelled diverged, a model-off run model off; the '
                  'label column is seed 1\'s, converged_seeds counts every seed')


FLOOR_RULE = ('the exact floor of a run, by superposition: a second plant copy with the same seeds '
              '(the same disturbance and noise) driven by the controller\'s output c without the '
              'dither, out of the loop; y_floor = y - y_copy + noise = (P[H[c+dither]] - P[H[c]]) + '
              'noise over the final 10 %, for every plant (the hysteresis of the stack included); the '
              'linearised floor (dither variance through the linear u->y impulse response, unit '
              'hysteresis gain) is kept beside it; a seed whose attenuation exceeds its exact floor by '
              'more than the 95 % interval of that margin over the tail\'s disturbance periods is an '
              'error of the study (beats_expected_floor_seeds, errors), never a result')


VERDICT_RULE = ('paired differences over the same seeds (seeds where either run diverged are left '
                'out), 95 % Student-t interval: agree = the interval lies on the paper\'s side of 0; '
                'disagree = it lies on the other side, or inside ±0.5 dB (no difference); otherwise '
                'not resolved')
