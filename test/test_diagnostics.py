"""/diagnostics: every running node has a status within 3 s of its start; the levels mean what
they say (OK while samples flow, STALE once the inputs stop, OK 'inactive' for an inactive
managed node)."""
import time

import pytest

from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros


@pytest.mark.serial   # a bound in seconds on a node's start: beside CPU-bound workers the
# lockstep plant's first status took 3.0-3.2 s in three CI rehearsals (alone: 0.1-1.2 s)
def test_every_running_node_has_a_status_within_3_s_of_its_start(ros_context, console, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    ns = console.namespace
    node = Node('diag_watch', context=ros_context)
    first: dict[str, tuple[float, object]] = {}

    def on_diag(msg):
        now = time.monotonic()
        for s in msg.status:
            first.setdefault(s.name, (now, s))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    seen: dict[str, float] = {}
    names = {f'{ns}/plant': 'plant_simulator', f'{ns}/str': 'str_controller',
             f'{ns}/recorder': 'bag_recorder'}
    procs = [console.start('plant_simulator', *console.ros_args('max_samples:=0')),
             console.start('str_controller', *console.ros_args()),
             console.start('bag_recorder', *console.ros_args(f'output:={tmp_path / "bag"}'))]
    try:
        end = time.monotonic() + 40.0
        while time.monotonic() < end and not (set(names) <= set(first) and set(names) <= set(seen)):
            ex.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            for name, space in node.get_node_names_and_namespaces():
                fq = f'{space.rstrip("/")}/{name}'
                if fq in names:
                    seen.setdefault(fq, now)
        outs = '\n'.join(p.output()[-1500:] for p in procs)
        assert set(names) <= set(seen), (seen, outs)
        assert set(names) <= set(first), (sorted(first), outs)
        delays = {name: first[name][0] - seen[name] for name in names}
        print('first /diagnostics status after the node appeared: '
              + ', '.join(f'{n.rsplit("/", 1)[-1]} {d:.2f} s' for n, d in delays.items()))
        assert all(d <= 3.0 for d in delays.values()), delays
        # a second round: the plant and the controller run, their statuses say so
        end = time.monotonic() + 5.0
        latest: dict[str, object] = {}

        def on_latest(msg):
            for s in msg.status:
                latest[s.name] = s

        node.create_subscription(DiagnosticArray, '/diagnostics', on_latest, 50)
        while time.monotonic() < end and not all(
                n in latest and dict((v.key, v.value) for v in latest[n].values).get(
                    'processed' if n.endswith('/str') else 'samples', '0') != '0'
                for n in (f'{ns}/plant', f'{ns}/str')):
            ex.spin_once(timeout_sec=0.05)
        st = latest[f'{ns}/str']
        values = {v.key: v.value for v in st.values}
        assert st.level == DiagnosticStatus.OK, (st.message, values)
        assert int(values['processed']) > 0 and values['lifecycle_state'] == 'active'
        assert 'gaps' in values and 'input_timeouts' in values
        plant = latest[f'{ns}/plant']
        assert plant.level == DiagnosticStatus.OK, plant.message
        assert 'timeouts' in {v.key for v in plant.values}
    finally:
        ex.shutdown()
        node.destroy_node()
    for p in procs:
        assert p.interrupt(15.0) == 0, p.output()[-2000:]


def test_stale_when_the_inputs_stop_and_ok_inactive(ros_context):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from anc_suite.nodes.plant import PlantSimulator
    from anc_suite.nodes.str_controller import StrController
    from anc_suite.ros.diagnostics import NodeStatus
    from anc_suite.testing import unique_namespace

    ns = unique_namespace()
    ctrl = StrController(context=ros_context, namespace=ns)
    idle = StrController('idle', parameter_overrides=[Parameter('autostart', value=False)],
                         context=ros_context, namespace=ns)
    plant = PlantSimulator(parameter_overrides=[Parameter('actuation_topic', value='none'),
                                                Parameter('max_samples', value=1500),
                                                Parameter('start_delay_s', value=0.0)],
                           context=ros_context, namespace=ns)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (ctrl, idle, plant):
        ex.add_node(n)
    period = 0.1
    st, st_idle = NodeStatus(ctrl, period), NodeStatus(idle, period)
    try:
        end = time.monotonic() + 20.0
        while ctrl.processed < 200 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        now = time.monotonic()
        first = st.status(now)
        assert first.level == DiagnosticStatus.OK and 'processed' in first.message
        assert st_idle.status(now).message == 'unconfigured (lifecycle)'
        while ctrl.processed < 1499 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)     # the plant stops after 1500 samples: y stops
        assert plant.finished
        levels = []
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=period)
            levels.append(st.status(time.monotonic()).level)
            if levels[-1] == DiagnosticStatus.STALE:
                break
        assert levels[-1] == DiagnosticStatus.STALE, levels
        assert 'inputs not heard' in st.status(time.monotonic()).message
    finally:
        ex.shutdown()
        for n in (ctrl, idle, plant):
            n.destroy_node()
