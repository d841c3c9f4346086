"""The lockstep loop of :func:`anc_compose.simulate` with fault-injection hooks (no ROS).

``closed_loop`` is the same order as ``simulate`` (y(k) → δ(k) → u(k) = step(y(k), u_applied(k−1),
δ(k)) → plant applies), with the real plant and controller cores of an experiment config; the
hooks replace the y the controller sees at chosen samples and act on the controller between
samples, so a disturbed run can be compared with the undisturbed one sample for sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from anc_compose.registry import CONTROLLERS
from anc_compose.simulate import _open_loop, _plant, make_controller, make_dither, resolve_config
from anc_control.metrics import attenuation_db


@dataclass
class Run:
    y: np.ndarray
    u: np.ndarray
    dither: np.ndarray
    ctrl: object
    snapshots: dict


def config(kind: str, samples: int, experiment: str = 'isolator', **sections) -> dict:
    cfg = {'experiment': experiment, 'controller': kind, 'samples': samples}
    for name, values in sections.items():
        cfg[name] = values
    return resolve_config(cfg)


def closed_loop(cfg: dict, inject=None, before=None, snapshot_at=(), inject_x=None) -> Run:
    """Run ``cfg``; ``inject(k, y) -> y_seen`` (or None = y), ``before(k, ctrl)`` is called before
    the controller's step k; ``snapshot_at``: sample indices at which a deep copy of the controller
    state is taken right before and right after its step (``snapshots[k] = (before, after, u)``).
    A controller that takes the plant's reference (fxlms) gets x(k), or ``inject_x(k, x)``."""
    import copy

    kind = cfg['controller']
    n = cfg['samples']
    plant = _plant(cfg)
    ctrl = make_controller(kind, cfg[kind])
    dith = make_dither(cfg['dither']) if kind == 'pdc' else None
    with_x = CONTROLLERS[kind].reference
    y = np.empty(n)
    u = np.empty(n)
    dv = np.zeros(n)
    snaps = {}
    snap = set(snapshot_at)
    yk = plant.reset(cfg['plant'].get('seed', 0))
    u_prev = None
    for k in range(n):
        y[k] = yk
        seen = yk if inject is None else inject(k, yk)
        if before is not None:
            before(k, ctrl)
        if k in snap:
            pre = copy.deepcopy(ctrl)
        if dith is not None:
            dv[k] = dith.sample()
            uk = ctrl.step(seen, u_prev=u_prev, dither=dv[k])
        elif with_x:
            x_seen = plant.x if inject_x is None else inject_x(k, plant.x)
            uk = ctrl.step(seen, x=x_seen, u_prev=u_prev)
            dv[k] = ctrl.dither
        else:
            uk = ctrl.step(seen, u_prev=u_prev)
        if k in snap:
            snaps[k] = (pre, copy.deepcopy(ctrl), uk)
        u[k] = uk
        yk = plant.step(uk)
        u_prev = plant.u_applied
    return Run(y, u, dv, ctrl, snaps)


def uncontrolled(cfg: dict) -> np.ndarray:
    return _open_loop(cfg, None)


def att_db(cfg: dict, y: np.ndarray, fraction: float = 0.1) -> float:
    """SPEC §8 attenuation of the run ``y`` over its final ``fraction``."""
    return attenuation_db(uncontrolled(cfg), y, fraction)


def state_arrays(ctrl) -> dict:
    """Copies of every adaptive state array of a controller core: θ, P and the filter weights."""
    out = {}
    if hasattr(ctrl, 'identifier'):                      # STR
        est = ctrl.identifier.estimator
        out['theta'] = np.array(est.theta, copy=True)
        if hasattr(est, 'P'):
            out['P'] = np.array(est.P, copy=True)
    if hasattr(ctrl, 'rls'):                             # PDC, FxLMS
        out['theta'] = np.array(ctrl.rls.theta, copy=True)
        out['P'] = np.array(ctrl.rls.P, copy=True)
        out['theta_model'] = ctrl.theta_model
    if hasattr(ctrl, 'g'):                               # PDC
        out['g'] = np.array(ctrl.g, copy=True)
        out['q'] = np.array(ctrl.q, copy=True)
    if hasattr(ctrl, 'feedback_path'):                   # FxLMS: W, the feedback model F̂
        out['w'] = np.array(ctrl.weights, copy=True)
        out['feedback_path'] = ctrl.feedback_path
        out['feedback_P'] = np.array(ctrl._fb.rls.P, copy=True)
    return out
