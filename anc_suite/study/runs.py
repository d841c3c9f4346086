"""The runs of ``anc study``: the paper's comparison as a table of runs (:data:`RUNS`), each plant's
study length and units, the configuration of a run and of its seeds (:func:`_overrides`,
:func:`_config`), and the rules the study judges by (diverged, converged, floor, verdict).

Seed 1 of every run goes through the node graph (:mod:`~anc_suite.study.graph_runs`), the other
seeds in-process (:mod:`~anc_suite.study.seeds`); :mod:`~anc_suite.study.measures` measures a
seed and :mod:`~anc_suite.study.aggregate` makes the rows.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from anc_compose.experiment import EXPERIMENTS, load_experiment
from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_compose.simulate import resolve_config
from anc_plants import plant_class

__all__ = ['RUNS', 'RunSpec', 'SAMPLES', 'QUICK_SAMPLES', 'DEFAULT_SEEDS', 'DIVERGED_RULE',
           'CONVERGED_RULE', 'FLOOR_RULE', 'VERDICT_RULE']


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


#: the architecture of the rows beyond the paper: feedback IMC-FxLMS (one sensor, d̂ = y − Ŝ[u])
_IMC = 'imc (beyond the paper)'


#: the runs of the comparison, in the paper's order; each plant's rows beyond the paper last
RUNS = (
    RunSpec('isolator/str', 'isolator', 'str', 'fig1', 40.0),
    RunSpec('isolator/pdc-offline-C', 'isolator', 'pdc', 'fig2', 4.07, _pdc('offline', 'C')),
    RunSpec('isolator/pdc-online-A', 'isolator', 'pdc', 'fig3', 12.58, _pdc('online', 'A')),
    RunSpec('isolator/pdc-online-B', 'isolator', 'pdc', 'fig4', 22.16, _pdc('online', 'B')),
    RunSpec('isolator/pdc-online-C', 'isolator', 'pdc', 'fig5', 18.56, _pdc('online', 'C')),
    RunSpec('isolator/imc', 'isolator', 'imc', _IMC, None),
    RunSpec('magnetostrictive/str', 'magnetostrictive', 'str', 'fig1', 21.2, paper_pp=(34.56, 3.0),
            paper_pp_ratio=True),
    RunSpec('magnetostrictive/pdc-online-B', 'magnetostrictive', 'pdc', 'fig4', 5.66,
            _pdc('online', 'B'), paper_pp=(34.56, 18.0), paper_pp_ratio=True),
    RunSpec('magnetostrictive/imc', 'magnetostrictive', 'imc', _IMC, None),
    RunSpec('duct/str', 'duct', 'str', 'fig1', 32.7, paper_pp=(2 * 1.125, 2 * 0.0625),
            paper_note='the paper says 32.7 dB; its amplitudes 1.125 → 0.0625 V imply '
                       f'{20 * math.log10(1.125 / 0.0625):.1f} dB'),
    RunSpec('duct/pdc-online-B', 'duct', 'pdc', 'fig4', 17.0, _pdc('online', 'B'),
            paper_pp=(2 * 0.86, 2 * 0.14),
            paper_note='the paper says 17 dB; its amplitudes 0.86 → 0.14 V imply '
                       f'{20 * math.log10(0.86 / 0.14):.1f} dB'),
    RunSpec('duct/imc', 'duct', 'imc', _IMC, None),
)


#: the paper's figure numbers of each run's time response (none for a row beyond the paper)
PAPER_FIGURE = {
    'isolator/str': 7, 'isolator/pdc-offline-C': 8, 'isolator/pdc-online-A': 9,
    'isolator/pdc-online-B': 10, 'isolator/pdc-online-C': 11, 'magnetostrictive/str': 13,
    'magnetostrictive/pdc-online-B': 14, 'duct/str': 16, 'duct/pdc-online-B': 17,
}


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
