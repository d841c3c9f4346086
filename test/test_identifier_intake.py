"""The identifier's batched intake (``intake_period_s`` > 0): the same samples, in the same order,
as per-message callbacks, also while another thread publishes concurrently with the takes."""
import time

import numpy as np
import pytest

from anc_control.armax import ArxIdentifier
from anc_suite.ros.graph import IDENTIFIER_INTAKE_S, NodeGraph
from anc_suite.testing import (
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

pytestmark = pytest.mark.ros

THETA = np.array([0.6, -0.2, 1.0, 0.4])    # y(k) = 0.6 y(k−1) − 0.2 y(k−2) + u(k−1) + 0.4 u(k−2)


def test_graph_batched_identifier_equals_callback_identifier(ros_context):
    """NodeGraph takes the identifier's inputs in batches outside the split form: θ after the run
    is bit-identical to the per-message callbacks' and every sample was processed once."""
    n = 1500
    theta, counters = {}, {}
    for period in (IDENTIFIER_INTAKE_S, 0.0):
        with NodeGraph('isolator', controller='str', samples=n, identifier=True,
                       overrides={'identifier': {'intake_period_s': period}},
                       context=ros_context, namespace=unique_namespace()) as graph:
            assert graph['identifier'].get_parameter('intake_period_s').value == period
            res = graph.run()
            theta[period] = graph['identifier'].core.theta.copy()
        counters[period] = res.counters['identifier']
    for period, c in counters.items():
        assert c['processed'] == n, (period, c)
        assert c['gaps'] == c['duplicates'] == c['u_prev_missing'] == c['late'] == 0, (period, c)
    np.testing.assert_array_equal(theta[IDENTIFIER_INTAKE_S], theta[0.0])
    assert np.abs(theta[0.0]).max() > 0.0


@pytest.mark.parametrize('controller, kw', [
    ('str', {'split': True}),
    ('pdc', {'identifier': True, 'overrides': {'pdc': {'model_source': 'topic'},
                                               'identifier': {'scheme': 'B'}}}),
    ('both', {'identifier': True, 'overrides': {'pdc': {'model_source': 'topic'},
                                                'identifier': {'scheme': 'B'}}}),
])
def test_a_controller_waiting_for_the_model_keeps_callbacks(ros_context, controller, kw):
    """The split-form STR, or a PDC with model_source: topic, waits for each model: there the
    graph leaves the identifier on callbacks (batches would delay every sample by up to a
    period)."""
    with NodeGraph('isolator', controller=controller, samples=50, context=ros_context,
                   namespace=unique_namespace(), **kw) as graph:
        assert graph['identifier'].get_parameter('intake_period_s').value == 0.0
    with NodeGraph('isolator', controller='pdc', samples=50, identifier=True,
                   context=ros_context, namespace=unique_namespace()) as graph:
        assert graph['identifier'].get_parameter('intake_period_s').value == IDENTIFIER_INTAKE_S


FEEDER = r"""
import sys, time
import numpy as np
from anc_suite.ros.dds import use_package_profile
use_package_profile()
import rclpy
from std_msgs.msg import Float64MultiArray
import anc_msgs_py
from anc_msgs_py.cdr import FrameEncoder

ns, path = sys.argv[1], sys.argv[2]
data = np.load(path)
y, u = data['y'], data['u']
rclpy.init()
node = rclpy.create_node('feeder', namespace=ns)
qos = anc_msgs_py.sample_qos()
pub_y = node.create_publisher(Float64MultiArray, anc_msgs_py.TOPICS['y'], qos)
pub_u = node.create_publisher(Float64MultiArray, anc_msgs_py.TOPICS['u_applied'], qos)
deadline = time.monotonic() + 20.0
while min(pub_y.get_subscription_count(), pub_u.get_subscription_count()) < 1:
    time.sleep(0.01)
    if time.monotonic() > deadline:
        sys.exit('identifier not matched')
time.sleep(0.2)
raw = FrameEncoder()
for k in range(y.size):
    if k:
        pub_u.publish(raw.scalar(k - 1, float(u[k - 1])))
    pub_y.publish(raw.scalar(k, float(y[k])))
    if k % 20 == 19:
        time.sleep(0.001)           # ~10-20k samples/s: the intake keeps every reader history short
for pub in (pub_u, pub_y):
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
node.destroy_node()
rclpy.shutdown()
"""


def test_publisher_in_another_process_every_sample_once_in_order(ros_context, tmp_path):
    """A publisher process sends u(k−1) then y(k), as the plant does; its samples arrive while the
    identifier's timer takes (the middleware's receive thread fills the histories concurrently).
    The u, y, u rounds never process a sample before its u(k−1) is in, so θ equals the offline
    estimator fed the same data, with nothing missing or counted as lost."""
    import subprocess
    import sys

    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from anc_suite.nodes.identifier import SystemIdentifier

    rng = np.random.default_rng(11)
    n = 6000
    u = rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(n):
        y[k] = (THETA[0] * (y[k - 1] if k >= 1 else 0.0) + THETA[1] * (y[k - 2] if k >= 2 else 0.0)
                + THETA[2] * (u[k - 1] if k >= 1 else 0.0)
                + THETA[3] * (u[k - 2] if k >= 2 else 0.0) + 1e-3 * rng.standard_normal())
    data = tmp_path / 'feed.npz'
    np.savez(data, y=y, u=u)
    ns = unique_namespace()
    ident = SystemIdentifier(parameter_overrides=[
        Parameter('n', value=2), Parameter('m', value=2), Parameter('delta', value=1e3),
        Parameter('intake_period_s', value=0.002)], context=ros_context, namespace=ns)
    ex = EventsExecutor(context=ros_context)
    ex.add_node(ident)
    feeder = subprocess.Popen([sys.executable, '-c', FEEDER, ns, str(data)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 40.0
        while (ident.k_next or 0) < n and time.monotonic() < deadline and feeder.poll() is None:
            ex.spin_once(timeout_sec=0.005)
        end = time.monotonic() + 2.0              # what arrived before the feeder exited
        while (ident.k_next or 0) < n and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.005)
        c = ident.counters()
        end = time.monotonic() + 10.0             # the feeder exits once its samples are acked
        while feeder.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        if feeder.poll() is None:
            feeder.kill()
        _out, err = feeder.communicate(timeout=10)
        ex.shutdown()
        ident.destroy_node()
    assert feeder.returncode == 0, err
    assert c['processed'] == n, c
    assert c['gaps'] == c['duplicates'] == c['u_prev_missing'] == c['late'] == 0, c
    ref = ArxIdentifier(2, 2, delta=1e3)
    for k in range(n):
        ref.update(y[k], u[k - 1] if k else 0.0)
    np.testing.assert_array_equal(ident.core.theta, ref.theta)
    np.testing.assert_allclose(ref.theta, THETA, atol=5e-3)
