"""The plant's ``~/switch_controller`` service: ros2_control's ``SwitchController`` semantics
for the controller that drives the plant.

A request names controllers to activate and to deactivate (the registry's node names: ``str``,
``pdc``, ``fxlms``, …), a strictness and a timeout. Activating a controller means: it drives the
plant from the next sample boundary on; deactivating the driving controller without activating
another one fades u linearly to 0 over ``fade_s`` and leaves the plant in open loop (u = 0).
Only one controller can drive (the plant has one actuator input): activating two is refused.

* **STRICT** (2): every named controller must be found, a controller to activate must be
  *ready* (its lifecycle state is active: it runs and is ready to drive) and a controller to
  deactivate must be the driving one; otherwise nothing changes and the reason is returned.
* **BEST_EFFORT** (1): what cannot be done is left out (and said in the reason); the rest is
  applied.

The change is applied at a sample boundary by the plant's own queue (the same path as a live
``actuation_topic`` change, which keeps working as the simple way): in lockstep the next
boundary, in realtime and in the realtime host the clock's. When a clock thread applies it the
service waits (at most ``timeout`` s) and answers with the sample index it took effect at; not
applied in time, the switch is withdrawn and refused.

No standard service type of the wheels carries these fields and no ``.srv`` can be built with
them, so the service is an ``rcl_interfaces/srv/SetParametersAtomically`` — every ROS 2 install
has it — whose request parameters are the fields of ``controller_manager_msgs/SwitchController``:
``activate_controllers`` (string[]), ``deactivate_controllers`` (string[]), ``strictness``
(integer, 1 or 2), ``timeout`` (double, s; 0: :data:`DEFAULT_TIMEOUT_S`) and, the suite's own,
``fade_s`` (double, s). The answer's ``successful`` is the switch's ``ok`` and ``reason`` says
what was done. :func:`switch_request` builds such a request.

Readiness: a controller composed in the realtime host is asked directly (its lifecycle state);
one in another process through its standard ``<name>/get_state`` service (relative to the
plant's namespace), called from an internal node on its own thread so that the plant's executor
is never needed for the answer.
"""
from __future__ import annotations

import threading
import time
from typing import Any

from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter

from anc_compose.node_params import OPEN_LOOP
from anc_compose.registry import CONTROLLERS

__all__ = ['SERVICE', 'BEST_EFFORT', 'STRICT', 'DEFAULT_TIMEOUT_S', 'FADE_S', 'ControllerSwitch',
           'Fade', 'switch_request', 'parse_request']

#: the service's name, relative to the plant node (``/plant/switch_controller``)
SERVICE = '~/switch_controller'
#: ros2_control's strictness values
BEST_EFFORT = 1
STRICT = 2
#: the wait for the boundary (and for a remote controller's state) when the request's timeout is 0
DEFAULT_TIMEOUT_S = 1.0
#: how long the driving controller's u fades to 0 when it is deactivated (s)
FADE_S = 0.05
#: a remote controller's state is asked again after this long (s)
STATE_TTL_S = 0.5


def switch_request(activate=(), deactivate=(), strictness: int = STRICT, timeout: float = 0.0,
                   fade_s: float = FADE_S) -> SetParametersAtomically.Request:
    """The request of a switch (see the module docstring)."""
    def strings(name, values):
        return ParameterMsg(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=list(values)))

    return SetParametersAtomically.Request(parameters=[
        strings('activate_controllers', activate), strings('deactivate_controllers', deactivate),
        ParameterMsg(name='strictness', value=ParameterValue(
            type=ParameterType.PARAMETER_INTEGER, integer_value=int(strictness))),
        ParameterMsg(name='timeout', value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=float(timeout))),
        ParameterMsg(name='fade_s', value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=float(fade_s)))])


def parse_request(parameters) -> dict:
    """The fields of a request (ValueError: the one line that says what is wrong)."""
    out: dict[str, Any] = {'activate_controllers': [], 'deactivate_controllers': [],
                           'strictness': STRICT, 'timeout': 0.0, 'fade_s': FADE_S}
    for msg in parameters:
        if msg.name not in out:
            raise ValueError(f'unknown field {msg.name!r}; the fields are {", ".join(out)}')
        value = Parameter.from_parameter_msg(msg).value
        if msg.name.endswith('_controllers'):
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise ValueError(f'{msg.name} must be a string array')
            value = list(value)
        elif msg.name == 'strictness':
            if value not in (BEST_EFFORT, STRICT):
                raise ValueError(f'strictness must be {BEST_EFFORT} (BEST_EFFORT) or {STRICT} '
                                 f'(STRICT), got {value!r}')
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    0.0 <= float(value) <= 60.0):
                raise ValueError(f'{msg.name} must be a number of seconds in [0, 60], got {value!r}')
            value = float(value)
        out[msg.name] = value
    return out


class Fade:
    """The driving controller's u faded linearly to 0 over ``n`` samples once the plant's
    ``actuation_topic`` became ``none``: installed as the plant's ``_u_shape`` (called with each
    sample's u before the plant steps), it removes itself when done."""

    def __init__(self, plant: Any, n: int):
        self.plant = plant
        self.n = max(int(n), 1)
        self.i = 0
        last = getattr(plant, '_last_ua', None)          # the u applied last, until a new one
        self.u0 = 0.0 if last is None else float(last)

    def __call__(self, k: int, u: float) -> float:
        if self.plant.actuation_topic != OPEN_LOOP:
            self.u0 = u                 # still driven: the u the fade starts from
            return u
        self.i += 1
        if self.i >= self.n:
            self.plant._u_shape = None
            return 0.0
        return self.u0 * (1.0 - self.i / self.n)


class ControllerSwitch:
    """The ``~/switch_controller`` service of a plant node (see the module docstring)."""

    def __init__(self, plant: Any):
        self.plant = plant
        self.switches = 0
        self.refused = 0
        self.last: dict[str, Any] = {}
        self._service = plant.create_service(SetParametersAtomically, SERVICE, self._on_request)
        self._asker: Any = None
        self._states: dict[str, tuple[str, float]] = {}

    def counters(self) -> dict:
        return {'switches': self.switches, 'switches_refused': self.refused}

    # -- readiness ----------------------------------------------------------------------------
    def _hosted(self) -> dict | None:
        host = getattr(self.plant, 'host', None)
        return None if host is None else host.controllers

    def state(self, name: str, timeout_s: float) -> str | None:
        """The lifecycle state label of controller ``name`` (None: not found)."""
        entry = CONTROLLERS.get(name)
        if entry is None:
            return None
        hosted = self._hosted()
        if hosted is not None:
            node = hosted.get(entry.topic)
            return None if node is None else str(getattr(node, 'lifecycle_state', 'active'))
        cached = self._states.get(name)
        if cached is not None and time.monotonic() - cached[1] < STATE_TTL_S:
            return cached[0]
        label = self._ask(name, timeout_s)
        if label is not None:
            self._states[name] = (label, time.monotonic())
        return label

    def _ask(self, name: str, timeout_s: float) -> str | None:
        """``<name>/get_state`` from the internal node's thread (bounded)."""
        from lifecycle_msgs.srv import GetState  # type: ignore[import-untyped]

        if self._asker is None:
            self._asker = _Asker(self.plant)
        return self._asker.ask(GetState, f'{name}/get_state', GetState.Request(), timeout_s)

    # -- the request ------------------------------------------------------------------------------
    def _on_request(self, request, response):
        try:
            ok, reason = self.switch(**parse_request(request.parameters))
        except ValueError as exc:
            ok, reason = False, str(exc)
        if not ok:
            self.refused += 1
        response.result = SetParametersResult(successful=ok, reason=reason)
        # (in a realtime host the line waits for the executor's next watchdog: logging costs
        # the sample clock tens to hundreds of µs of the interpreter lock)
        self.plant.log_change(f'switch_controller: {"done" if ok else "refused"}: {reason}')
        return response

    def switch(self, activate_controllers, deactivate_controllers, strictness=STRICT,
               timeout=0.0, fade_s=FADE_S) -> tuple[bool, str]:
        """Plan and queue a switch; (ok, what was done or why not)."""
        plant = self.plant
        timeout_s = float(timeout) or DEFAULT_TIMEOUT_S
        strict = strictness == STRICT
        driving = plant.actuation_topic
        notes: list[str] = []
        if len(activate_controllers) > 1:
            return False, (f'activate_controllers {activate_controllers}: one controller drives '
                           'the plant, name at most one')
        target = None
        for name in activate_controllers:
            state = self.state(name, timeout_s)
            if state != 'active':
                why = (f'{name} is not found' if state is None
                       else f'{name} is not ready (lifecycle state {state}, not active)')
                if strict:
                    return False, why
                notes.append(why + ': left out')
                continue
            target = CONTROLLERS[name].topic
        stop = False
        for name in deactivate_controllers:
            entry = CONTROLLERS.get(name)
            if entry is None or (self._hosted() is not None and self.state(name, timeout_s) is None):
                if strict:
                    return False, f'{name} is not found'
                notes.append(f'{name} is not found: left out')
            elif entry.topic != driving:
                if strict:
                    return False, f'{name} is not driving the plant ({driving} is)'
                notes.append(f'{name} is not driving: nothing to deactivate')
            else:
                stop = True
        if target is None and not stop:
            return True, '; '.join(notes) or 'nothing to switch'
        new = target if target is not None else OPEN_LOOP
        if new == driving:
            return True, '; '.join([*notes, f'{new} drives already'])
        if target is None:
            plant._u_shape = Fade(plant, round(float(fade_s) / plant.dt))
        k_asked = plant.k
        n_changes = len(plant.changes)
        results = plant.set_parameters([Parameter('actuation_topic', value=new)])
        if not results[0].successful:
            plant._u_shape = None
            return False, results[0].reason
        what = (f'{new} drives' if target is not None
                else f'{driving} deactivated: u fades to 0 over {fade_s:g} s, open loop')
        if not _clock_thread(plant):
            self._done(new, k_asked)
            return True, '; '.join([*notes, f'{what} from the next sample boundary (k >= {k_asked})'])
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            k = _applied_at(plant, n_changes, new)
            if k is not None:
                self._done(new, k)
                return True, '; '.join([*notes, f'{what} from k={k}'])
            time.sleep(1e-3)         # (the GIL is left to the clock between looks)
        with plant._lock:                     # not applied in time: withdrawn
            k = _applied_at(plant, n_changes, new)
            if k is None:
                plant._pending.pop('actuation_topic', None)
                plant._u_shape = None
        if k is not None:
            self._done(new, k)
            return True, '; '.join([*notes, f'{what} from k={k}'])
        return False, f'not applied within {timeout_s:g} s: withdrawn'

    def _done(self, topic: str, k: int) -> None:
        self.switches += 1
        self.last = {'topic': topic, 'k': k}

    def close(self) -> None:
        if self._asker is not None:
            self._asker.close()
            self._asker = None


def _clock_thread(plant: Any) -> bool:
    """True when a clock thread (realtime, the realtime host's) applies the plant's changes."""
    return getattr(plant, '_sclock', None) is not None


def _applied_at(plant: Any, n_before: int, topic: str) -> int | None:
    for k, changes in plant.changes[n_before:]:
        if changes.get('actuation_topic') == topic:
            return int(k)
    return None


class _Asker:
    """An internal node of the plant's context on its own executor thread, for the service calls
    the switch makes while the plant's executor runs the request."""

    def __init__(self, owner: Any):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node(f'_{owner.get_name()}_switch', context=owner.context,
                         namespace=owner.get_namespace(), use_global_arguments=False,
                         enable_rosout=False, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=owner.context)
        self.executor.add_node(self.node)
        self._clients: dict[str, Any] = {}
        self._stop = False
        self._thread = threading.Thread(target=self._spin, name='switch-asker', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context went away: the asker ends
                return

    def ask(self, srv_type, name: str, request, timeout_s: float):
        """The answer's ``current_state.label`` (None: no such service, or no answer in time)."""
        client = self._clients.get(name)
        if client is None:
            client = self._clients[name] = self.node.create_client(srv_type, name)
        end = time.monotonic() + timeout_s
        while not client.service_is_ready():
            if time.monotonic() >= end:
                return None
            time.sleep(0.005)
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        answer = future.result() if done.wait(max(0.0, end - time.monotonic())) else None
        if answer is None:
            return None
        return str(answer.current_state.label)

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.executor.shutdown()
        self.node.destroy_node()
