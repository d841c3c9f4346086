"""The plant's switch_controller service (ros2_control SwitchController semantics): a switch
STR → PDC in the realtime host at 2 kHz puts no late tick around it; STRICT refuses a target
that is not ready; BEST_EFFORT leaves it out; deactivating the driver fades u to 0."""
from __future__ import annotations

import copy
import functools
import re
import threading
import time

import numpy as np
import pytest

from anc_compose.registry import CONTROLLERS, SECTIONS, driver_codes
from anc_compose.simulate import resolve_config
from anc_control.blas import single_blas_thread
from anc_suite.ros.switch import BEST_EFFORT, STRICT, switch_request
from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    fifo_thread,
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

pytestmark = pytest.mark.ros


@functools.lru_cache(maxsize=None)
def _resolved(experiment: str, samples: int) -> dict:
    return resolve_config({'experiment': experiment, 'controller': 'str', 'samples': samples,
                           'plant': {'max_samples': samples, 'actuation_topic': 'str/u'}})


def _overrides(samples: int, **plant) -> dict:
    cfg = copy.deepcopy(_resolved('magnetostrictive', samples))
    over = {n: dict(v) for n, v in cfg.items() if n in SECTIONS and isinstance(v, dict)}
    over['plant'].update(host_controllers=['str', 'pdc'], **plant)
    return over


def _call(ros_context, plant, request, timeout=10.0):
    """The service call of a plain client node; the plant's service is served by the same
    executor (this thread)."""
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    node = Node('switch_client', context=ros_context, namespace=plant.get_namespace())
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(plant)
    try:
        cli = node.create_client(SetParametersAtomically, f'{plant.get_name()}/switch_controller')
        assert cli.wait_for_service(timeout_sec=timeout)
        fut = cli.call_async(request)
        ex.spin_until_future_complete(fut, timeout_sec=timeout)
        assert fut.done()
        return fut.result().result
    finally:
        ex.remove_node(plant)
        ex.shutdown()
        node.destroy_node()


#: a switch client outside the suite (rclpy and rcl_interfaces only): ready once the service is
#: up, calls it when a line comes on stdin, prints the answer
CLIENT = r"""
import json, sys, threading
import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
rclpy.init()
node = rclpy.create_node('switch_client', namespace=sys.argv[1])
cli = node.create_client(SetParametersAtomically, 'plant/switch_controller')
assert cli.wait_for_service(timeout_sec=30.0)
print('ready', flush=True)
sys.stdin.readline()
P = lambda n, **v: Parameter(name=n, value=ParameterValue(**v))
req = SetParametersAtomically.Request(parameters=[
    P('activate_controllers', type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=['pdc']),
    P('deactivate_controllers', type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=['str']),
    P('strictness', type=ParameterType.PARAMETER_INTEGER, integer_value=2),
    P('timeout', type=ParameterType.PARAMETER_DOUBLE, double_value=1.0)])
fut = cli.call_async(req)
rclpy.spin_until_future_complete(node, fut, timeout_sec=10.0)
r = fut.result().result
print(json.dumps({'successful': r.successful, 'reason': r.reason}), flush=True)
"""


def _switch_in_the_host(ros_context) -> int:
    """STR → PDC through the plant's switch service from another process, one second into a
    2.5 s realtime run of the host at 2 kHz: the switch lands at a sample boundary (the driver
    codes of the history), u stays finite; returns the late ticks within 50 ms either side."""
    import json
    import subprocess
    import sys

    from rclpy.experimental import EventsExecutor

    from anc_suite.nodes.realtime_host import build_host

    rate, seconds = 2000, 2.5
    n = int(rate * seconds)
    ns = unique_namespace()
    plant = build_host(_overrides(n, mode='realtime', start_delay_s=60.0),
                       context=ros_context, namespace=ns)
    plant.keep_history(n)
    client = subprocess.Popen([sys.executable, '-c', CLIENT, ns], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(client.stdout), daemon=True)
    reader.start()
    ex = EventsExecutor(context=ros_context)
    try:
        for node in (plant, *plant.host_nodes):
            ex.add_node(node)
        end = time.monotonic() + 40.0
        while 'ready\n' not in lines and client.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert 'ready\n' in lines, lines
        time.sleep(0.5)                  # the client's start-up is over before the clock runs
        plant.host_start()
        asked = False
        end = time.monotonic() + 30.0
        # as the console script: the executor thread just below the clock
        with fifo_thread(9), single_blas_thread():
            while not plant.finished and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
                if not asked and plant.k >= rate:          # one second in
                    asked = True
                    client.stdin.write('go\n')
                    client.stdin.flush()
        client.wait(10.0)
        reader.join(5.0)
        answer = json.loads(lines[-1])
        assert answer['successful'], lines
        k_sw = int(re.search(r'from k=(\d+)', answer['reason']).group(1))
        drv = plant.history['driver']
        codes = driver_codes()
        assert drv[k_sw - 1] == codes['str/u'] and (drv[k_sw:] == codes['pdc/u']).all()
        late = plant.host.stats.late_between(k_sw - rate // 20, k_sw + rate // 20)
        near = [j - k_sw for j in plant.host.stats.late_at if abs(j - k_sw) <= rate // 2]
        c = plant.counters()
    finally:
        if client.poll() is None:
            client.kill()
            client.wait(5.0)
        ex.shutdown()
        plant.destroy_node()
    print(f'switch STR -> PDC at k={k_sw}: {late} late ticks within 50 ms either side; '
          f'run: {c["late_ticks"]} late of {c["ticks"]}; within 500 ms (k - k_switch): {near}')
    assert np.isfinite(plant.history['u']).all()
    return late


@pytest.mark.serial
def test_str_to_pdc_in_the_realtime_host_switches_at_a_sample_boundary(ros_context):
    _switch_in_the_host(ros_context)


@pytest.mark.slow
@pytest.mark.serial
def test_str_to_pdc_in_the_realtime_host_puts_no_late_tick_around_the_switch(ros_context):
    """The timing of the same switch: no late tick within 50 ms of it (a timing figure, which
    a busy machine can break: in make test-slow)."""
    assert _switch_in_the_host(ros_context) == 0


def test_strict_refuses_a_target_that_is_not_ready_best_effort_leaves_it_out(ros_context):
    """In the host (lockstep): pdc composed but not activated, fxlms not composed."""
    from anc_suite.nodes.realtime_host import build_host

    over = _overrides(400, max_samples=0)     # (the executor serving the calls runs samples)
    over['pdc'] = {**over.get('pdc', {}), 'autostart': False}
    plant = build_host(over, context=ros_context, namespace=unique_namespace())
    try:
        plant.host_start(clock=False)
        pdc = next(nd for nd in plant.host_nodes if nd.get_name() == 'pdc')
        assert pdc.lifecycle_state == 'unconfigured'
        res = _call(ros_context, plant, switch_request(['pdc'], ['str'], STRICT))
        assert not res.successful and 'pdc is not ready' in res.reason and 'unconfigured' in res.reason
        res = _call(ros_context, plant, switch_request(['fxlms'], [], STRICT))
        assert not res.successful and 'fxlms is not found' in res.reason
        res = _call(ros_context, plant, switch_request(['pdc', 'str'], [], BEST_EFFORT))
        assert not res.successful and 'at most one' in res.reason
        res = _call(ros_context, plant, switch_request(['pdc'], [], BEST_EFFORT))
        assert res.successful and 'left out' in res.reason
        for _ in range(50):
            plant.host_tick()
        assert plant.actuation_topic == 'str/u' and plant.switch.switches == 0
        assert plant.switch.refused == 3
        # ready once active: the same STRICT request now switches at the next boundary
        pdc.trigger_configure()
        pdc.trigger_activate()
        res = _call(ros_context, plant, switch_request(['pdc'], ['str'], STRICT))
        assert res.successful, res.reason
        k_asked = int(re.search(r'k >= (\d+)', res.reason).group(1))
        plant.host_tick()
        assert plant.actuation_topic == 'pdc/u'
        assert plant.changes[-1][1] == {'actuation_topic': 'pdc/u'}
        assert plant.changes[-1][0] >= k_asked and plant.switch.last['topic'] == 'pdc/u'
    finally:
        plant.destroy_node()


@pytest.mark.parametrize('how', ['switch', 'lifecycle'])
def test_deactivating_the_driver_fades_u_to_zero(ros_context, how):
    """Through the switch (fade_s 20 ms) or the driving controller's own lifecycle deactivate
    (in the host: the switch's default fade, 50 ms)."""
    from anc_suite.nodes.realtime_host import build_host
    from anc_suite.ros.switch import FADE_S

    n, fade_s = 1200, 0.02 if how == 'switch' else FADE_S
    plant = build_host(_overrides(n), context=ros_context, namespace=unique_namespace())
    try:
        plant.keep_history(n)
        plant.host_start(clock=False)
        for _ in range(600):
            plant.host_tick()
        if how == 'switch':
            ok, reason = plant.switch.switch([], ['str'], STRICT, 0.0, fade_s)
            assert ok, reason
        else:
            ctrl = next(nd for nd in plant.host_nodes if nd.get_name() == 'str')
            ctrl.trigger_deactivate()
            assert ctrl.lifecycle_state == 'inactive' and not ctrl.lifecycle_active
        k0 = plant.k
        while not plant.finished:
            plant.host_tick()
        u, u0 = plant.history['u_cmd'], plant.history['u'][k0 - 1]
        steps = round(fade_s * 2000)
        assert plant.actuation_topic == 'none' and u0 != 0.0
        assert u[k0] == pytest.approx(u0 * (1 - 1 / steps), rel=1e-12)
        ramp = u[k0:k0 + steps] / u0
        assert np.allclose(ramp, 1 - np.arange(1, steps + 1) / steps, atol=1e-12)
        assert (u[k0 + steps:] == 0.0).all()
        assert CONTROLLERS['str'].topic == 'str/u'
    finally:
        plant.destroy_node()


def test_separate_processes_strict_asks_the_controllers_lifecycle_state(ros_context, console):
    """Lockstep plant, STR driving, FxLMS started unconfigured, each in its own process: the
    plant asks fxlms/get_state; STRICT refuses until a lifecycle client activated it."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    cfg = console.params_file('isolator')
    plant = console.start('plant_simulator', *console.ros_args(
        'max_samples:=0', 'actuation_topic:=str/u', params_file=cfg))
    console.start('str_controller', *console.ros_args(params_file=cfg))
    fx = console.start('fxlms_controller', *console.ros_args('autostart:=false', params_file=cfg))
    node = Node('switch_client', context=ros_context, namespace=console.namespace)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)

    def call(cli, req, timeout=20.0):
        assert cli.wait_for_service(timeout_sec=timeout), cli.srv_name
        fut = cli.call_async(req)
        ex.spin_until_future_complete(fut, timeout_sec=timeout)
        assert fut.done(), cli.srv_name
        return fut.result()

    try:
        sw = node.create_client(SetParametersAtomically, 'plant/switch_controller')
        change = node.create_client(ChangeState, 'fxlms/change_state')
        # until the plant has found the fxlms process (its start and discovery take a while
        # beside CPU-bound tests): bounded, each answer a refusal
        end = time.monotonic() + 30.0
        while True:
            res = call(sw, switch_request(['fxlms'], ['str'], STRICT, 5.0)).result
            if 'fxlms is not found' not in res.reason or time.monotonic() > end:
                break
            assert not res.successful
            time.sleep(0.2)
        assert not res.successful and 'fxlms is not ready' in res.reason, (res.reason, fx.output())
        for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert call(change, ChangeState.Request(transition=Transition(id=tid))).success
        time.sleep(0.6)                       # past the plant's cache of the state (0.5 s)
        res = call(sw, switch_request(['fxlms'], ['str'], STRICT, 5.0)).result
        assert res.successful, res.reason
        res = call(sw, switch_request([], ['str'], BEST_EFFORT)).result
        assert res.successful and 'str is not driving' in res.reason
        end = time.monotonic() + 20.0
        while "actuation_topic='fxlms/u'" not in plant.output() and time.monotonic() < end:
            time.sleep(0.1)
        assert re.search(r"parameter change at k=\d+: actuation_topic='fxlms/u'", plant.output())
    finally:
        ex.shutdown()
        node.destroy_node()
    assert plant.interrupt(15.0) == 0
