"""Guarantee 9: input safety.

* the recorder never overwrites an existing bag (or anything else) unless told to, and with
  ``overwrite`` it replaces only a bag;
* every string parameter of every node (introspected) is a validated choice or a checked
  path/label;
* nothing evaluates parameter text: a Python expression with a side effect given to every string
  parameter (live, at start-up, through ``--ros-args -p`` and through ``anc param set``) is
  refused or kept verbatim, and the side effect never happens.
"""
from __future__ import annotations

import hashlib
import signal
import subprocess
import uuid
from pathlib import Path

import pytest
from rcl_interfaces.msg import ParameterType as PT

from anc_suite import bag as bagio

from .conftest import BIN, start, stop
from .test_parameters import TABLE, _choices, _make


def _payload(tmp_path) -> tuple[str, Path]:
    target = Path('/tmp') / f'anc_pwned_{uuid.uuid4().hex}'
    return f"__import__('os').system('touch {target}')", target


def _hash_tree(path: Path) -> dict:
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob('*')) if p.is_file()}


def _record_small_bag(ros, path, run_id='first'):
    from std_msgs.msg import Float64MultiArray

    import anc_msgs_py
    from anc_suite.nodes.recorder import BagRecorder

    rec = ros.node(BagRecorder, params={'output': str(path), 'topics': ['plant/y'], 'run_id': run_id})
    feeder = ros.raw_node(f'feeder_{uuid.uuid4().hex[:6]}')
    pub = feeder.create_publisher(Float64MultiArray, 'plant/y', anc_msgs_py.sample_qos())
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    for k in range(50):
        pub.publish(anc_msgs_py.encode(k, [float(k)]))
    assert ros.spin_until(lambda: sum(rec.stats()['recorded'].values()) >= 50, 10.0)
    rec.close()
    return rec


def test_recorder_never_overwrites_unless_told(ros, tmp_path):
    from anc_suite.nodes.recorder import BagRecorder

    bag = tmp_path / 'run1'
    _record_small_bag(ros, bag)
    before = _hash_tree(bag)
    # an existing bag: refused, untouched
    with pytest.raises(ValueError) as exc:
        ros.node(BagRecorder, params={'output': str(bag)})
    assert 'exists' in str(exc.value) and 'overwrite' in str(exc.value)
    assert _hash_tree(bag) == before
    # a directory that is not a bag, even with overwrite: refused, the user's file kept
    other = tmp_path / 'notes'
    other.mkdir()
    (other / 'thesis.txt').write_text('irreplaceable')
    with pytest.raises(ValueError) as exc:
        ros.node(BagRecorder, params={'output': str(other), 'overwrite': True})
    assert 'not a rosbag2 bag' in str(exc.value)
    assert (other / 'thesis.txt').read_text() == 'irreplaceable'
    # a regular file and a symlink to the bag: refused
    f = tmp_path / 'file.mcap'
    f.write_bytes(b'data')
    link = tmp_path / 'link'
    link.symlink_to(bag)
    for target in (f, link):
        with pytest.raises(ValueError):
            ros.node(BagRecorder, params={'output': str(target), 'overwrite': True})
    assert f.read_bytes() == b'data' and _hash_tree(bag) == before


def test_recorder_overwrite_true_replaces_only_a_bag(ros, tmp_path):
    bag = tmp_path / 'run2'
    _record_small_bag(ros, bag, run_id='first')
    from std_msgs.msg import Float64MultiArray

    import anc_msgs_py
    from anc_suite.nodes.recorder import BagRecorder

    rec = ros.node(BagRecorder, params={'output': str(bag), 'overwrite': True, 'topics': ['plant/y'],
                                        'run_id': 'second'})
    feeder = ros.raw_node('feeder_over')
    pub = feeder.create_publisher(Float64MultiArray, 'plant/y', anc_msgs_py.sample_qos())
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    for k in range(10):
        pub.publish(anc_msgs_py.encode(k, [1.0]))
    assert ros.spin_until(lambda: sum(rec.stats()['recorded'].values()) >= 10, 10.0)
    rec.close()
    data = bagio.read_bag(bag, topics=['plant/y'])
    assert data.series['/plant/y'].samples == 10
    assert data.summary.suite.get('run_id') == 'second'


def test_recorder_console_script_refuses_an_existing_bag(ros, tmp_path, procs):
    bag = tmp_path / 'run3'
    _record_small_bag(ros, bag)
    before = _hash_tree(bag)
    p = start('bag_recorder', {'output': str(bag)}, log_path=tmp_path / 'rec.log')
    procs.append(p)
    code = p.wait(60)
    assert code != 0, 'bag_recorder started over an existing bag'
    assert 'exists' in (tmp_path / 'rec.log').read_text()
    assert _hash_tree(bag) == before


# --------------------------------------------------------------------------------------------
def _string_params():
    out = []
    for kind, rows in TABLE.items():
        seen = set()
        for name, _case, _value, ro in rows:
            if name in seen:
                continue
            seen.add(name)
            out.append((kind, name, ro))
    return out


def _is_string(node, name) -> bool:
    return node.describe_parameter(name).type in (PT.PARAMETER_STRING, PT.PARAMETER_STRING_ARRAY)


@pytest.fixture(scope='module')
def nodes(tmp_path_factory):
    import rclpy

    from .conftest import fresh_domain

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    tmp = tmp_path_factory.mktemp('inj')
    made = {}

    def get(kind):
        if kind not in made:
            made[kind] = _make(ctx, kind, tmp)
        return made[kind]
    get.ctx, get.tmp = ctx, tmp
    try:
        yield get
    finally:
        for n in made.values():
            close = getattr(n, 'close', None)
            if close:
                close()
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _refused_everywhere(nodes, kind, name, value) -> bool:
    """True when ``value`` is refused live (with a reason) and at start-up (with a reason)."""
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter

    node = nodes(kind)
    res = node.set_parameters_atomically([Parameter(name, value=value)])
    if res.successful:
        return False
    try:
        made = _make(nodes.ctx, kind, nodes.tmp, **{name: value})
    except (ValueError, TypeError, ParameterException) as exc:
        return bool(str(exc).strip())
    close = getattr(made, 'close', None)
    if close:
        close()
    made.destroy_node()
    return False


def test_every_string_parameter_is_a_choice_or_a_checked_path_or_label(nodes):
    """Choice parameters refuse a non-choice (the table test); every other string parameter must
    be checked too: text with a newline and a control character is refused everywhere."""
    unchecked = []
    n = 0
    for kind, name, _ro in _string_params():
        node = nodes(kind)
        if not _is_string(node, name):
            continue
        n += 1
        desc = node.describe_parameter(name)
        junk = 'bad\n name\x07'
        value = [junk] if desc.type == PT.PARAMETER_STRING_ARRAY else junk
        if _choices(desc):
            continue    # a non-choice is refused live and at start-up: test_parameters.py
        if not _refused_everywhere(nodes, kind, name, value):
            unchecked.append(f'{kind}.{name}')
    assert n >= 10
    assert not unchecked, f'string parameters taking unchecked text: {unchecked}'


def test_no_string_parameter_evaluates_its_text(nodes, tmp_path):
    from rclpy.parameter import Parameter

    payload, target = _payload(tmp_path)
    checked = 0
    for kind, name, _ro in _string_params():
        node = nodes(kind)
        if not _is_string(node, name):
            continue
        is_array = node.describe_parameter(name).type == PT.PARAMETER_STRING_ARRAY
        value = [payload] if is_array else payload
        before = node.get_parameter(name).value
        res = node.set_parameters_atomically([Parameter(name, value=value)])
        if res.successful:
            got = node.get_parameter(name).value
            assert list(got) == value if is_array else got == value, (kind, name, got)
            if getattr(node, 'has_pending', False):
                node.apply_pending(0)
            node.set_parameters_atomically([Parameter(name, value=before)])
            if getattr(node, 'has_pending', False):
                node.apply_pending(0)
        else:
            assert res.reason.strip()
            assert node.get_parameter(name).value == before
        # at start-up (read-only parameters are only ever set there)
        try:
            made = _make(nodes.ctx, kind, nodes.tmp, **{name: value})
        except Exception as exc:  # noqa: BLE001 - a refusal must say why
            assert str(exc).strip()
        else:
            got = made.get_parameter(name).value
            assert (list(got) == value) if is_array else (got == value)
            close = getattr(made, 'close', None)
            if close:
                close()
            made.destroy_node()
        checked += 1
    assert checked >= 10
    assert not target.exists(), 'a parameter value was evaluated as code'


def test_ros_args_and_anc_param_set_do_not_evaluate_text(ros, tmp_path, procs):
    payload, target = _payload(tmp_path)
    bag = tmp_path / 'inj'
    rec = start('bag_recorder', {'output': str(bag), 'topics': ['plant/y'], 'run_id': f'"{payload}"'},
                log_path=tmp_path / 'rec.log')
    dith = start('dither_generator', None, log_path=tmp_path / 'dither.log')
    procs += [rec, dith]
    node = ros.raw_node('prober')
    assert ros.spin_until(lambda: 'dither' in node.get_node_names()
                          and (bag / 'metadata.yaml').exists(), 60.0)
    anc = str(BIN / 'anc')
    r = subprocess.run([anc, 'param', 'set', 'dither', 'distribution', payload], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0 and 'distribution' in (r.stdout + r.stderr)
    r = subprocess.run([anc, 'param', 'get', 'dither', 'distribution'], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and 'uniform' in r.stdout
    assert stop(rec, signal.SIGINT) == 0 and stop(dith, signal.SIGINT) == 0
    assert bagio.open_summary(bag).suite.get('run_id') == payload     # kept verbatim, as text
    assert not target.exists(), 'parameter text was evaluated'
