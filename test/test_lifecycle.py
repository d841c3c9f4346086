"""Managed controllers: a lifecycle client that knows nothing of the suite (only lifecycle_msgs
services) drives ``str_controller -p autostart:=false``; inactive means nothing on ``str/u``."""
import pytest

from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros


def _call(node, client, request, timeout=10.0):
    """A plain rclpy service call: wait for the server, send, spin until the answer."""
    from rclpy.executors import SingleThreadedExecutor

    assert client.wait_for_service(timeout_sec=timeout), f'{client.srv_name} never appeared'
    future = client.call_async(request)
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        executor.spin_until_future_complete(future, timeout_sec=timeout)
    finally:
        executor.remove_node(node)
        executor.shutdown()
    assert future.done(), f'{client.srv_name}: no answer within {timeout} s'
    return future.result()


def test_outside_client_drives_str_through_the_lifecycle_services(ros_context, console):
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
    from rclpy.node import Node

    proc = console.start('str_controller', '--ros-args', '-p', 'autostart:=false')
    node = Node('lifecycle_client', context=ros_context)
    try:
        change = node.create_client(ChangeState, '/str/change_state')
        get = node.create_client(GetState, '/str/get_state')
        avail = node.create_client(GetAvailableTransitions, '/str/get_available_transitions')

        def state():
            return _call(node, get, GetState.Request(), 20.0).current_state

        first = state()
        assert (first.id, first.label) == (State.PRIMARY_STATE_UNCONFIGURED, 'unconfigured'), \
            proc.output()
        labels = {t.transition.label for t in
                  _call(node, avail, GetAvailableTransitions.Request()).available_transitions}
        assert 'configure' in labels and 'activate' not in labels
        seen = []
        for tid, want in ((Transition.TRANSITION_CONFIGURE, State.PRIMARY_STATE_INACTIVE),
                          (Transition.TRANSITION_ACTIVATE, State.PRIMARY_STATE_ACTIVE),
                          (Transition.TRANSITION_DEACTIVATE, State.PRIMARY_STATE_INACTIVE)):
            ok = _call(node, change, ChangeState.Request(transition=Transition(id=tid))).success
            assert ok, proc.output()
            now = state()
            seen.append(now.label)
            assert now.id == want, (seen, proc.output())
        assert seen == ['inactive', 'active', 'inactive']
        # a transition the state machine does not have from here is refused, state unchanged
        bad = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE))
        assert not _call(node, change, bad).success
        assert state().id == State.PRIMARY_STATE_INACTIVE
        assert proc.poll() is None
    finally:
        node.destroy_node()
    assert proc.interrupt(10.0) == 0


def test_inactive_controller_publishes_nothing_and_takes_over_once_active(ros_context):
    """In-process lockstep graph (open loop plant): an inactive STR sends no u; activated, it
    answers every later sample."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from anc_suite.nodes.plant import PlantSimulator
    from anc_suite.nodes.str_controller import StrController
    from anc_suite.testing import SampleCollector, unique_namespace

    ns = unique_namespace()
    ctrl = StrController(parameter_overrides=[Parameter('autostart', value=False)],
                         context=ros_context, namespace=ns)
    plant = PlantSimulator(parameter_overrides=[Parameter('actuation_topic', value='none'),
                                                Parameter('max_samples', value=0),
                                                Parameter('start_delay_s', value=0.0)],
                           context=ros_context, namespace=ns)
    col = SampleCollector(ros_context, ['plant/y', 'str/u'], namespace=ns)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (ctrl, plant):
        ex.add_node(n)
    try:
        def spin_until(pred, timeout):
            return col.spin_until(lambda: (ex.spin_once(timeout_sec=0.01), pred())[1], timeout)

        assert spin_until(lambda: col.count('plant/y') >= 300, 20.0)
        assert ctrl.lifecycle_state == 'unconfigured' and col.count('str/u') == 0
        ctrl.trigger_configure()
        assert spin_until(lambda: col.count('plant/y') >= 600, 20.0)
        assert ctrl.lifecycle_state == 'inactive' and col.count('str/u') == 0
        ctrl.trigger_activate()
        k_on = ctrl.k_next            # the first sample it answers
        assert ctrl.lifecycle_active and k_on is not None and k_on > 0
        assert spin_until(lambda: col.count('str/u') >= 200, 20.0), (
            f"str/u {col.count('str/u')}, plant/y {col.count('plant/y')}, k_on {k_on}, "
            f"k_next {ctrl.k_next}, state {ctrl.lifecycle_state}: {ctrl.counters()}")
        got = sorted(col.data['str/u'])
        assert got[0] >= k_on and got == list(range(got[0], got[0] + len(got)))
    finally:
        col.close()
        ex.shutdown()
        plant.destroy_node()
        ctrl.destroy_node()
    assert rclpy.ok(context=ros_context)


@pytest.mark.parametrize('module, cls', [
    ('anc_suite.nodes.str_controller', 'StrController'),
    ('anc_suite.nodes.pdc_controller', 'PdcController'),
    ('anc_suite.nodes.fxlms_controller', 'FxlmsController'),
    ('anc_suite.nodes.identifier', 'SystemIdentifier'),
])
def test_every_managed_node_autostarts_and_its_autostart_is_read_only(ros_context, module, cls):
    import importlib

    from rclpy.parameter import Parameter

    from anc_suite.testing import unique_namespace

    node_cls = getattr(importlib.import_module(module), cls)
    ns = unique_namespace()
    on = node_cls(context=ros_context, namespace=ns)
    off = node_cls('waiting', parameter_overrides=[Parameter('autostart', value=False)],
                   context=ros_context, namespace=ns)
    try:
        assert (on.lifecycle_state, on.lifecycle_active) == ('active', True)
        assert (off.lifecycle_state, off.lifecycle_active) == ('unconfigured', False)
        res = on.set_parameters([Parameter('autostart', value=False)])[0]
        assert not res.successful and 'read-only' in res.reason
        off.trigger_configure()
        off.trigger_activate()
        off.trigger_deactivate()
        off.trigger_cleanup()
        assert off.lifecycle_state == 'unconfigured' and off.lifecycle_transitions == 4
    finally:
        on.destroy_node()
        off.destroy_node()
