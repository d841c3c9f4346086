"""CPU cost of one bag segment and of one message in ``anc_suite.bag.writer.SegmentedBagWriter``.

Usage: ``python scripts/bag_segment_cost.py [mcap|sqlite3] [messages per topic per segment]``
(run it with ``PYTHONPATH`` set to the tree to measure, e.g. two checkouts one after the other).

Segments like the recorder's in a study run: 7 topics of one-sample ``Float64MultiArray`` frames,
written with ``write_batch`` in batches of 20 per topic (the recorder's drain), then ``split()``;
fsync off (the recorder's default). CPU time (``time.process_time``), which other load on a
shared machine disturbs less than wall time. Prints medians over 30 segments after 2 warm-ups:
the whole segment, the split (close, move, metadata rewrite), the open (the first write: a new
storage file and its 7 topics) and the write per message.
"""
import statistics
import sys
import tempfile
import time
from pathlib import Path

import anc_msgs_py
from anc_suite import bag as bagio

BATCH, SEGMENTS, WARMUP = 20, 30, 2
TOPICS = ['/plant/y', '/plant/u', '/plant/d', '/str/u', '/identifier/model', '/dither/delta',
          '/pdc/d_hat']


def main(storage: str = 'mcap', per_topic: int = 1000) -> None:
    from rosbags.typesys import Stores, get_typestore

    from anc_suite.nodes.recorder import _to_rosbags_qos

    ts = get_typestore(Stores.ROS2_KILTED)       # (works on trees older than anc_msgs_py.cdr too)
    frames = [bytes(ts.serialize_cdr(anc_msgs_py.encode_typestore(k, [0.5], ts), anc_msgs_py.MSG_TYPE))
              for k in range(per_topic)]
    qos = (_to_rosbags_qos(anc_msgs_py.sample_qos()),)
    whole, opened, split, per_message = [], [], [], []
    clock = time.process_time
    with tempfile.TemporaryDirectory() as tmp:
        writer = bagio.SegmentedBagWriter(Path(tmp) / 'b', storage=storage, fsync=False)
        for topic in TOPICS:
            writer.add_topic(bagio.TopicSpec(topic, anc_msgs_py.MSG_TYPE, qos))
        stamp = 10**18
        for _ in range(SEGMENTS + WARMUP):
            t0 = clock()
            writes = 0.0
            for pos in range(0, per_topic, BATCH):
                for topic in TOPICS:
                    items = [(stamp + k, frames[k]) for k in range(pos, min(pos + BATCH, per_topic))]
                    a = clock()
                    writer.write_batch(topic, items)
                    if pos == 0 and topic == TOPICS[0]:
                        opened.append(clock() - a)
                    else:
                        writes += clock() - a
            t1 = clock()
            writer.split()
            split.append(clock() - t1)
            whole.append(clock() - t0)
            per_message.append(writes / (per_topic * len(TOPICS) - min(BATCH, per_topic)))
            stamp += 10**9
        writer.close()

    def ms(values):
        return statistics.median(values[WARMUP:]) * 1e3
    print(f'{storage}: {len(TOPICS)} topics x {per_topic} messages per segment: segment {ms(whole):.2f} '
          f'ms, split {ms(split):.2f} ms, open {ms(opened):.2f} ms, per message '
          f'{ms(per_message) * 1e3:.2f} us (CPU)')


if __name__ == '__main__':
    main(sys.argv[1] if len(sys.argv) > 1 else 'mcap', int(sys.argv[2]) if len(sys.argv) > 2 else 1000)
