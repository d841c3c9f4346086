"""``anc view``: the foxglove.sdk.v1 handshake on 127.0.0.1:8765, a channel for a running
plant's plant/y within 8 s, and messages that carry the plant's samples."""
from __future__ import annotations

import json
import struct
import time

import pytest

from anc_suite.testing import (
    SampleCollector,
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros

foxglove = pytest.importorskip('foxglove', reason='anc view needs foxglove-sdk (requirements.txt)')
ws_client = pytest.importorskip('websockets.sync.client',
                                reason='the test client needs websockets (requirements-dev.txt)')


def _connect(deadline: float, subprotocol: str = 'foxglove.sdk.v1'):
    while True:
        try:
            return ws_client.connect('ws://127.0.0.1:8765', subprotocols=[subprotocol],
                                     open_timeout=2.0)
        except (OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def _port_free(port: int) -> bool:
    import socket

    with socket.socket() as s:
        try:
            s.bind(('127.0.0.1', port))
        except OSError:
            return False
    return True


def test_view_advertises_plant_y_within_8_s_and_carries_its_samples(ros_context, console):
    if not _port_free(8765):
        pytest.skip('127.0.0.1:8765 is in use by another process (an anc view already running?)')
    plant = console.start('plant_simulator', *console.ros_args(
        'plant:=magnetostrictive', 'mode:=realtime', 'actuation_topic:=none', 'max_samples:=0'))
    col = SampleCollector(ros_context, ['plant/y'], namespace=console.namespace).start()
    try:
        assert col.spin_until(lambda: col.count('plant/y') > 50, 30.0), plant.output()
        t0 = time.monotonic()
        view = console.start('anc', 'view')
        topic = f'{console.namespace}/plant/y'
        ws = _connect(t0 + 30.0)
        try:
            assert ws.subprotocol == 'foxglove.sdk.v1'
            info = json.loads(ws.recv(timeout=10.0))
            assert info['op'] == 'serverInfo'
            channel = None
            while channel is None and time.monotonic() - t0 < 30.0:
                msg = ws.recv(timeout=10.0)
                if isinstance(msg, str) and json.loads(msg)['op'] == 'advertise':
                    for ch in json.loads(msg)['channels']:
                        if ch['topic'] == topic:
                            channel = ch
            took = time.monotonic() - t0
            assert channel is not None, view.output()
            print(f'anc view: {topic} advertised {took:.1f} s after the view was started')
            assert took <= 8.0
            assert channel['encoding'] == 'json' and channel['schemaEncoding'] == 'jsonschema'
            assert 'value' in json.loads(channel['schema'])['properties']
            ws.send(json.dumps({'op': 'subscribe',
                                'subscriptions': [{'id': 7, 'channelId': channel['id']}]}))
            batches = []
            end = time.monotonic() + 10.0
            while len(batches) < 30 and time.monotonic() < end:     # 1.5 s of batches
                msg = ws.recv(timeout=5.0)
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    sub_id, _log_time = struct.unpack_from('<IQ', msg, 1)
                    assert sub_id == 7
                    batches.append(json.loads(msg[13:]))
        finally:
            ws.close()
        assert len(batches) == 30, view.output()
        time.sleep(0.3)                     # the collector has what the batches carry
        truth = dict(col.data['plant/y'])
        pairs = [(k, v) for b in batches for k, v in zip(b['k'], b['value'], strict=True)]
        assert len(pairs) >= 20
        assert all(k in truth and truth[k] == v for k, v in pairs), pairs[:5]
        assert all(b['stamp']['sec'] > 0 and b['decimation'] >= 1 for b in batches)
        ks = [k for k, _ in pairs]
        assert ks == sorted(ks) and len(set(ks)) == len(ks)
        # 2 kHz decimated to at most 200 samples per second once the rate is measured: 10, or
        # 11 when a burst of late deliveries put a little over 2,000 samples into the measured
        # second (seen once in a loaded CI run)
        last = batches[-1]['decimation']
        assert last in (10, 11), [(b['decimation'], len(b['k']), b['k'][:1]) for b in batches]
        assert all(k % last == 0 for k in batches[-1]['k'])
        # the old subprotocol name is not spoken
        from websockets.exceptions import InvalidStatus

        with pytest.raises(InvalidStatus, match='400'):
            ws_client.connect('ws://127.0.0.1:8765', subprotocols=['foxglove.websocket.v1'],
                              open_timeout=3.0)
    finally:
        col.close()
    assert view.interrupt(10.0) == 0, view.output()
