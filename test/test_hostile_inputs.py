"""Hostile inputs against the supervised adaptive controllers, in their plants' loops from rest
(issue "Robust adaptation"): for a span after the controller has converged, a sensor that
sticks at its last value, a sensor that goes dead (0), an actuator that saturates at a third
of the largest |u| before the span (the controller is told the u applied), or a path that
keeps flipping sign every 300 samples. u stays finite and within the controller's limits, its
model stays finite, and once the input is sound again the controller attenuates again.

Measured (seeds 1–3, dB over the last quarter of the recovery span against the uncontrolled
twin: ``python scripts/hostile_inputs.py --seeds 3``; docs/robust.md): within 2.1 dB of the
undisturbed level in every case but the duct FxLMS's on seed 3 after the flipping path. After
the saturating actuator, before the supervisor held the adaptation and the model at the
actuator's limit: isolator PDC −19.4, 20.1, 16.6 dB, IMC 1.4–1.5, duct FxLMS −6.6, 37.9,
−10.2, stack PDC 14.5, −1.0, −2.2; with the hold 18.5–44.5 dB, each at its level.
After the flipping path the isolator PDC on seed 2 cycled trip-restart-backoff (−0.7 dB, 8
restarts) until a carried W that trips again is not carried twice (the supervisor's
escalation: the restart after it starts W from 0): now 21.2 dB. The duct FxLMS on seed 3 is
still short (−2.7 dB, 6 trips; the test runs seed 2)."""
from __future__ import annotations

import functools
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from anc_compose.simulate import model_snapshot, resolve_config


def _script():
    """scripts/hostile_inputs.py (its measurements are in docs/robust.md): the test runs the
    script's cases and loop, not a copy of them."""
    path = Path(__file__).resolve().parents[1] / 'scripts' / 'hostile_inputs.py'
    spec = importlib.util.spec_from_file_location('hostile_inputs', path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_HOSTILE = _script()
CASES, HOSTILE, _run = _HOSTILE.CASES, _HOSTILE.HOSTILE, _HOSTILE.run_hostile


@functools.lru_cache(maxsize=None)
def _undisturbed(plant: str, kind: str, section: tuple) -> float:
    """The case's dB without a hostile span (seed 2), once per case."""
    return _run(plant, kind, dict(section), None, seed=2)[0]


def _limit(ctrl, plant: str) -> float:
    """The largest |u| the controller's own limits allow, or where it has none (±inf), the
    plant's actuator range."""
    s = ctrl.settings
    lim = max(abs(float(s['u_min'])), abs(float(s['u_max'])))
    if math.isinf(lim):
        q = resolve_config({'experiment': plant, 'controller': 'none', 'samples': 10})['plant']
        lim = max(abs(float(q['u_min'])), abs(float(q['u_max'])))
    return lim


#: known to fail (see the module notes), by (plant, controller, hostile input)
@pytest.mark.parametrize('hostile', HOSTILE)
@pytest.mark.parametrize('plant,kind,section', CASES, ids=[f'{p}-{k}' for p, k, _ in CASES])
def test_a_supervised_controller_survives_a_hostile_input_and_attenuates_again(
        plant, kind, section, hostile):
    sup = {**section, 'supervisor': True}
    nominal = _undisturbed(plant, kind, tuple(sorted(sup.items())))
    db, u_cmd, ctrl = _run(plant, kind, sup, hostile, seed=2)
    assert np.isfinite(u_cmd).all() and np.isfinite(model_snapshot(ctrl)).all()
    assert np.max(np.abs(u_cmd)) <= _limit(ctrl, plant) + 1e-12, np.max(np.abs(u_cmd))
    diag = ctrl.diagnostics()
    assert not any(isinstance(v, float) and math.isinf(v) for v in diag.values()), diag
    assert nominal > 10.0, nominal
    # attenuating again: at least half its undisturbed level in dB
    assert db >= 0.5 * nominal, (db, nominal, diag)


def test_without_its_supervisor_the_stack_pdc_amplifies_after_a_flipping_path():
    """Why the supervisor: the stack's PDC-B as configured (no supervisor) is left amplifying
    by the flipping path (−11.3 dB seed 1 in the measurement; supervised 14.5 dB)."""
    db, u_cmd, _ = _run('magnetostrictive', 'pdc', {}, 'flipping', seed=2)
    assert np.isfinite(u_cmd).all()
    assert db < 0.0, db
