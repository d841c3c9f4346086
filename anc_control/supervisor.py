"""A supervisor for the adaptive controllers: fall back safely when the loop amplifies.

A controller that adapts on a wrong model (a secondary path that changed by more than 90° of
phase, say) can make y larger than it would be with no control at all, and stay there. The
supervisor compares the running rms of y with the controller's own estimate of the uncontrolled
level — the rms of y measured while the controller's output c is held at 0 (the dither goes on)
— and acts when y stays above it:

1. *measure* (``window`` samples, at the start and after every restart): c is held at 0 (gain
   0) and adaptation of the control filter is held; the mean square of y over the window's
   second half is the uncontrolled level L² (the first half lets the plant settle: the ring-down
   of a loop that was just faded out, or the build-up of the response from rest).
2. *run*: gain 1, the controller adapts; the running mean square of y (exponential, memory
   ``window`` samples, started at L²) is watched. When it stays above L²·10^(margin/10) for
   ``hold`` consecutive samples, the supervisor trips (counted in ``trips``).
3. *fade* (``fade`` samples): the gain on c falls linearly to 0 (no step in u), adaptation held.
   At its end the controller restarts its adaptation (``take_restart`` is True once; counted in
   ``restarts``): the controller zeroes its filter and makes its models alert again, and the
   supervisor measures the level afresh (1.). ``restart: carry`` (the default of the
   controllers with a control filter W on a tone and a secondary-path model: the FxLMS, the IMC,
   the online PDC) does not throw W away: the W of the last time y was below the uncontrolled
   level is kept with the model's response at the tone then, and once the level is measured
   (the model re-identified from the dither meanwhile) W comes back through the change of the
   model at the tone (:func:`carry_weights`: a path that flipped sign flips W), counted in
   ``carried``; a carried W after which the supervisor trips again before y has been below the
   level is not carried twice: that restart starts W from 0 (the next step; counted in
   ``dropped``); ``zero``: W from 0. With ``backoff`` < 1 each restart also backs off
   the controller's step: ``scale`` = backoff^restarts multiplies it (the FxLMS step, the PDC's
   offline loop gain), so that a loop that went unstable with one step starts over with a
   smaller one instead of repeating the same cycle.
4. *off* — the last resort: with ``max_restarts`` > 0, the trip after that many restarts fades
   u to 0 and stays there (``given_up``; adaptation held, logged once): a plant the controller
   cannot follow (the STR's b₁ of the wrong sign, say) is left uncontrolled rather than
   amplified again and again.

*The actuator on its limit* — the u applied at k − 1 was smaller in magnitude than the u the
controller sent, while the controller is the one driving (:meth:`Supervisor.observe_u`: the
applied u equalled its own within the last ``LIMIT_MEMORY`` samples; a controller that only
watches another's loop never matches, and a replay's rounding is not a limit) — holds the
adaptation of the control filter (``adapt`` is False) and tells the controller to hold its
secondary-path model (``hold_model``), counted in ``limited``, logged once: an FxLMS that goes
on adapting against an output it does not get winds its weights up, and its model learns a
dither that was clipped. The detector goes on watching y, so a loop that amplifies while
saturated is still faded.

Each action is counted, and logged once (the first trip and the first restart, through the
``log`` callable; later ones are counted only), so that a path that keeps changing does not
flood the log. Bad samples (``step(None)``) hold the detector and the phase's clock stays.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from anc_control.schema import Param

__all__ = ['Supervisor', 'SUPERVISOR_PARAMS', 'supervisor_settings', 'make_supervisor',
           'carry_weights', 'WeightCarrier', 'make_carrier', 'carrier_counts']

#: the supervisor's parameters, as a controller declares them (a change rebuilds the supervisor)
SUPERVISOR_PARAMS = {
    'supervisor': Param(False, kind=bool,
                        doc='supervisor: y above the own estimate of the uncontrolled level for '
                            'supervisor_hold samples fades u to 0 and restarts the adaptation'),
    'supervisor_window': Param(600, 1, 10_000_000, kind=int, unit='samples',
                               doc='supervisor: length of the level measurement with c = 0 and '
                                   'memory of the running rms of y'),
    'supervisor_hold': Param(300, 1, 10_000_000, kind=int, unit='samples',
                             doc='supervisor: samples the running rms of y stays above the level '
                                 'before the fade'),
    'supervisor_fade': Param(300, 1, 10_000_000, kind=int, unit='samples',
                             doc='supervisor: samples of the linear fade of c to 0'),
    'supervisor_margin_db': Param(1.0, 0.0, 40.0, unit='dB',
                                  doc='supervisor: the running rms of y counts as above the '
                                      'uncontrolled level beyond this margin'),
    'supervisor_max_restarts': Param(0, 0, 1_000_000, kind=int, unit='1',
                                     doc='supervisor: the last resort: after this many restarts '
                                         'the next trip fades u to 0 for good (given up; 0 = '
                                         'restart without limit)'),
    'supervisor_restart': Param('carry', kind=str, choices=('carry', 'zero'),
                                doc='supervisor: what a restart does with the control filter W '
                                    '(FxLMS, IMC, online PDC): carry = the last W kept while y '
                                    'was below the level, through the re-identified model\'s '
                                    'change at the tone; zero = W from 0'),
    'supervisor_backoff': Param(1.0, 0.0, 1.0, lo_open=True, unit='1',
                                doc='supervisor: at each restart the controller\'s adaptation '
                                    'step (and the PDC\'s offline loop gain) is multiplied by '
                                    'this factor (1 = start over with the same step)'),
}
SUPERVISOR_PARAMS = {k: replace(p, rebuilds=('supervisor',)) for k, p in SUPERVISOR_PARAMS.items()}

MEASURE, RUN, FADE, OFF = 'measure', 'run', 'fade', 'off'

#: samples since the applied u last equalled the controller's own within which a smaller applied
#: u counts as the actuator's limit (beyond: the controller is not the one driving)
LIMIT_MEMORY = 1000
#: relative tolerance of "the applied u equals the u sent" (rounding of a replay)
LIMIT_RTOL = 1e-9

_LOG = logging.getLogger('anc_control.supervisor')


def supervisor_settings(values: dict) -> dict:
    """Every supervisor parameter from ``values`` (defaults for those missing), checked;
    ValueError naming an unknown name or a value outside its domain."""
    unknown = set(values) - set(SUPERVISOR_PARAMS)
    if unknown:
        raise ValueError(f'unknown parameter(s): {sorted(unknown)}')
    return {k: p.check(k, values.get(k, p.default)) for k, p in SUPERVISOR_PARAMS.items()}


class Supervisor:
    """The measure → run → fade → restart cycle of the module notes.

    Parameters
    ----------
    window, hold, fade : int
        Samples (≥ 1) of the level measurement and the running rms's memory, of the time above
        the level before a trip, of the fade.
    margin_db : float
        Margin (dB, ≥ 0) above the level that counts as above.
    backoff : float
        Factor in (0, 1] on the controller's step at each restart (1: no backoff).
    max_restarts : int
        Restarts ≥ 0 before the supervisor gives up (u faded to 0 for good); 0: no limit.
    log : callable or None
        Called with one line at the first trip and the first restart (default: the
        ``anc_control.supervisor`` logger's warning).
    """

    def __init__(self, window: int = 600, hold: int = 300, fade: int = 300,
                 margin_db: float = 1.0, log: Callable[[str], None] | None = None,
                 backoff: float = 1.0, max_restarts: int = 0):
        spec = SUPERVISOR_PARAMS
        self.backoff = spec['supervisor_backoff'].check('backoff', backoff)
        self.max_restarts = spec['supervisor_max_restarts'].check('max_restarts', max_restarts)
        self.window = spec['supervisor_window'].check('window', window)
        self.hold = spec['supervisor_hold'].check('hold', hold)
        self.fade = spec['supervisor_fade'].check('fade', fade)
        self.margin_db = spec['supervisor_margin_db'].check('margin_db', margin_db)
        self._ratio = 10.0 ** (self.margin_db / 10.0)
        self._nu = 1.0 - 1.0 / self.window
        self._log = _LOG.warning if log is None else log
        self.trips = 0
        self.restarts = 0
        self.limited = 0             # samples the adaptation was held: the actuator on a limit
        self._limited = False
        self._since_match = LIMIT_MEMORY + 1
        self._logged: set[str] = set()
        self._start_measure()

    def _start_measure(self) -> None:
        self.state = MEASURE
        self._i = 0
        self._sum = 0.0
        self._above = 0
        self._restart = False
        self.gain = 0.0
        self.level = math.nan        # the uncontrolled rms (nan until measured)
        self.ms = math.nan           # the running mean square of y

    @property
    def scale(self) -> float:
        """The factor on the controller's step: backoff^restarts (1 before any restart)."""
        return self.backoff ** self.restarts

    @property
    def given_up(self) -> bool:
        """The last resort was taken: u stays faded to 0 (state ``off``)."""
        return self.state == OFF

    @property
    def below(self) -> bool:
        """Running, and the running mean square of y below the uncontrolled level (no
        margin): the controller attenuates."""
        return self.state == RUN and self.ms < self.level * self.level

    @property
    def adapt(self) -> bool:
        """The controller may adapt its filter at this sample: running, and the actuator
        applied what the controller sent."""
        return self.state == RUN and not self._limited

    @property
    def hold_model(self) -> bool:
        """The actuator clipped the last u: the controller's secondary-path model holds."""
        return self._limited

    def observe_u(self, sent: float, applied: float | None) -> None:
        """Compare the u the controller sent at k − 1 with the u applied (None: not known):
        call once a sample before :meth:`step`. A smaller |applied| while the controller drives
        (see the module notes) marks this sample limited."""
        limited = False
        if applied is not None and math.isfinite(applied) and math.isfinite(sent):
            if abs(applied - sent) <= LIMIT_RTOL * max(1.0, abs(sent)):
                self._since_match = 0
            else:
                self._since_match += 1
                limited = abs(applied) < abs(sent) and self._since_match <= LIMIT_MEMORY
        self._limited = limited and self.state == RUN
        if self._limited:
            self.limited += 1
            self._once('limited', 'supervisor: the actuator did not apply the u sent (on its '
                                  'limit): adaptation and the secondary-path model held while it '
                                  'lasts (counted in limited; logged once)')

    def take_restart(self) -> bool:
        """True once when a fade has ended: the controller restarts its adaptation now."""
        r = self._restart
        self._restart = False
        return r

    def _once(self, kind: str, text: str) -> None:
        if kind not in self._logged:
            self._logged.add(kind)
            self._log(text)

    def step(self, y: float | None) -> float:
        """Take y(k) (None: a bad sample, the detector holds) and return the gain in [0, 1] on
        the controller's output c(k) for this sample."""
        if y is not None and not math.isfinite(y):
            y = None
        st = self.state
        if st == MEASURE:
            if y is not None:
                self._i += 1
                if self._i > self.window // 2:      # the second half: the settled plant
                    self._sum += y * y
                if self._i >= self.window:
                    used = self.window - self.window // 2
                    self.level = math.sqrt(self._sum / used)
                    self.ms = self._sum / used
                    self.state = RUN
                    self._above = 0
            self.gain = 0.0
            return 0.0
        if st == RUN:
            if y is not None:
                self.ms = self._nu * self.ms + (1.0 - self._nu) * y * y
                if self.ms > self._ratio * self.level * self.level:
                    self._above += 1
                else:
                    self._above = 0
                if self._above >= self.hold:
                    self.trips += 1
                    self._once('trip', f'supervisor: y rms {math.sqrt(self.ms):.4g} above the '
                                       f'uncontrolled level {self.level:.4g} for {self.hold} '
                                       f'samples: fading u to 0 (counted in trips; logged once)')
                    self.state = FADE
                    self._i = 0
            self.gain = 1.0 if self.state == RUN else 1.0 - 1.0 / self.fade
            if self.state == FADE:
                self._i = 1
            return self.gain
        if st == OFF:
            self.gain = 0.0
            return 0.0
        # FADE: linear to 0 over `fade` samples, then restart and measure afresh (or, after
        # max_restarts restarts, stay off)
        self._i += 1
        if self._i >= self.fade and self.max_restarts and self.restarts >= self.max_restarts:
            self.state = OFF
            self.gain = 0.0
            self._once('off', f'supervisor: gave up after {self.restarts} restarts: u held at 0 '
                              f'(supervisor_state 3; reset or a change of a supervisor '
                              f'parameter starts it again)')
            return 0.0
        if self._i >= self.fade:
            self.restarts += 1
            self._once('restart', 'supervisor: u faded to 0, adaptation restarted, the '
                                  'uncontrolled level measured afresh (counted in restarts; '
                                  'logged once)')
            self._start_measure()
            self._restart = True
            return 0.0
        self.gain = 1.0 - self._i / self.fade
        return self.gain

    def diagnostics(self) -> dict:
        """``supervisor_trips``, ``supervisor_restarts``, ``supervisor_limited`` (samples with the
        adaptation held: the actuator on a limit), ``supervisor_level`` (the uncontrolled
        rms; nan while measuring), ``supervisor_state`` (0 measure, 1 run, 2 fade),
        ``supervisor_scale`` (the factor on the step after the backoffs so far); state 3: given
        up (off)."""
        return {'supervisor_trips': self.trips, 'supervisor_restarts': self.restarts,
                'supervisor_limited': self.limited,
                'supervisor_level': self.level, 'supervisor_scale': self.scale,
                'supervisor_state': {MEASURE: 0, RUN: 1, FADE: 2, OFF: 3}[self.state]}


def make_carrier(p: dict, sup: Supervisor | None, tone: Callable[[], float],
                 model_at: Callable[[float], complex]) -> WeightCarrier | None:
    """The :class:`WeightCarrier` of a controller's settings ``p`` with its supervisor ``sup``
    (None without a supervisor or with ``supervisor_restart: zero``)."""
    if sup is None or p['supervisor_restart'] != 'carry':
        return None
    return WeightCarrier(p['supervisor_window'] // 4, tone, model_at)


def make_supervisor(p: dict, log: Callable[[str], None] | None = None) -> Supervisor | None:
    """The :class:`Supervisor` of a controller's settings ``p`` (its ``supervisor_*`` keys), or
    None when ``p['supervisor']`` is off."""
    if not p.get('supervisor', False):
        return None
    return Supervisor(p['supervisor_window'], p['supervisor_hold'], p['supervisor_fade'],
                      p['supervisor_margin_db'], log=log,
                      backoff=p.get('supervisor_backoff', 1.0),
                      max_restarts=p.get('supervisor_max_restarts', 0))


def carry_weights(w: np.ndarray, r_old: complex, r_new: complex, omega: float):
    """The FIR ``w`` (on a tone of ``omega`` rad/sample) filtered by the two-tap h whose response
    at the tone is ``r_old / r_new``: what keeps the loop's response at the tone, W·S, when the
    model of S changed from ``r_old`` to ``r_new`` there; the result has the length of ``w``.
    None when that cannot be computed (a zero or non-finite response, ω at 0 or π)."""
    s = math.sin(omega) if math.isfinite(omega) else 0.0
    if not (abs(s) > 1e-6 and np.isfinite([r_old, r_new]).all() and r_new != 0):
        return None
    r = complex(r_old) / complex(r_new)
    h1 = -r.imag / s
    h0 = r.real - h1 * math.cos(omega)
    out = np.convolve(w, [h0, h1])[:w.size]
    return out if np.isfinite(out).all() else None


class WeightCarrier:
    """The supervisor's ``restart: carry`` for a controller with a control filter W on a tone:
    :meth:`keep` every ``every`` samples while the supervisor sees y below the uncontrolled
    level (W, the tone, the model's response there); :meth:`restarted` at a restart;
    :meth:`carry` at each sample after it returns, once the level has been measured again, the
    kept W through the re-identified model's change at the tone (:func:`carry_weights`; None
    when there is nothing to carry). ``tone()`` gives the controller's tone estimate (rad/sample,
    NaN without one) and ``model_at(ω)`` its model's response there; both are asked only when
    W is kept or carried, never on the other samples."""

    def __init__(self, every: int, tone: Callable[[], float],
                 model_at: Callable[[float], complex]):
        self.every = max(1, int(every))
        self.tone, self.model_at = tone, model_at
        self._n = 0
        self.w: np.ndarray | None = None
        self.omega = math.nan
        self.response = complex(math.nan, math.nan)
        self.pending = False
        self.carried = 0
        self.dropped = 0
        self._tried = False     # the kept W was carried, and nothing was kept since

    def keep(self, sup: Supervisor, w: np.ndarray) -> None:
        self._n += 1
        if self.pending or self._n % self.every or not sup.below:
            return
        omega = self.tone()
        if not math.isfinite(omega):
            return
        r = complex(self.model_at(omega))
        if np.isfinite(r) and r != 0:
            self.w, self.omega, self.response = w.copy(), omega, r
            self._tried = False

    def restarted(self) -> None:
        """A restart: the kept W is carried when the level has been measured, unless it was
        carried before and y never came below the level after it (nothing kept since): then
        the next step, W from 0 (counted in ``dropped``)."""
        if self._tried and self.w is not None:
            self.w = None
            if not self.dropped:
                _LOG.warning('supervisor: the carried W tripped again: this restart starts W '
                             'from 0 (counted in supervisor_dropped; logged once)')
            self.dropped += 1
        self._tried = False
        self.pending = self.w is not None

    def carry(self, sup: Supervisor, size: int):
        """The W to take now (``size`` taps: a W kept before the filter was re-sized is not
        carried), or None."""
        if not self.pending or sup.state != RUN:
            return None
        self.pending = False
        assert self.w is not None
        if self.w.size != size:
            return None
        out = carry_weights(self.w, self.response, complex(self.model_at(self.omega)), self.omega)
        if out is not None:
            self.carried += 1
            self._tried = True
        return out


def carrier_counts(carrier: WeightCarrier | None) -> dict[str, int]:
    """A supervised controller's diagnostics of its carrier: ``supervisor_carried`` and
    ``supervisor_dropped`` (0 without one: ``supervisor_restart: zero``)."""
    return {'supervisor_carried': 0 if carrier is None else carrier.carried,
            'supervisor_dropped': 0 if carrier is None else carrier.dropped}
