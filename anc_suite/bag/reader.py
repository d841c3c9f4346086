"""Reading bags: summaries and per-topic sample series (no rclpy import).

:func:`read_bag` opens a bag (a directory with ``metadata.yaml``, split or not, mcap or sqlite3)
with rosbags' ``AnyReader`` and the stock typestore and decodes float topics into per-topic sample
series (:class:`Series`): this suite's ``Float64MultiArray`` frames (``k0=<index>`` label, decoded
from their CDR by :mod:`anc_msgs_py.cdr`) and plain
``std_msgs/msg/Float64`` / ``Float32`` / ``Float64MultiArray`` / ``Float32MultiArray`` (whose
samples are indexed in message order). Duplicated sample indices are dropped (first wins) and
counted, as are gaps. Every failure a user can cause raises :class:`BagError` with a one-line
message that names the offending file.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from anc_msgs_py import cdr
from anc_suite.bag.writer import SUITE_KEY, BagError

__all__ = ['FLOAT_TYPES', 'BagSummary', 'TopicSummary', 'Series', 'ModelSeries', 'BagData',
           'open_summary', 'read_bag', 'read_series', 'read_models', 'resolve_topic']


#: float message types this module can turn into sample series
FLOAT_TYPES = ('std_msgs/msg/Float64MultiArray', 'std_msgs/msg/Float32MultiArray',
               'std_msgs/msg/Float64', 'std_msgs/msg/Float32')


@dataclass
class TopicSummary:
    """A topic as the bag's metadata describes it."""

    name: str
    msgtype: str
    message_count: int


@dataclass
class BagSummary:
    """What a bag's metadata says: files, topics, counts, times, this suite's custom data."""

    path: Path
    storage: str
    files: list
    topics: dict
    message_count: int
    start_ns: int
    duration_ns: int
    custom: dict
    suite: dict

    @property
    def dt(self) -> float | None:
        """Sample period (s) recorded by this suite, or None."""
        dt = self.suite.get('dt')
        return float(dt) if isinstance(dt, (int, float)) and dt > 0 else None

    @property
    def plant(self) -> str | None:
        return self.suite.get('plant') or None

    @property
    def period_samples(self) -> int | None:
        """Disturbance period in samples recorded by this suite, or None."""
        p = self.suite.get('period_samples')
        return int(p) if isinstance(p, int) and not isinstance(p, bool) and p > 0 else None


@dataclass
class Series:
    """Samples of one float topic, sorted by sample index (duplicates dropped, first wins).

    ``indices`` (int64) and ``values`` (float64) have equal length; ``stamps_ns`` is the bag
    (receive) timestamp of the message that carried each sample. ``labelled`` is False when the
    messages carried no ``k0`` label (indices are then the message order).
    """

    topic: str
    msgtype: str
    messages: int
    indices: np.ndarray
    values: np.ndarray
    stamps_ns: np.ndarray
    duplicates: int = 0
    gaps: int = 0
    gap_runs: int = 0
    malformed: int = 0
    labelled: bool = True
    first_gaps: list = field(default_factory=list)
    span_ns: int = 0       # last − first bag timestamp over all messages of the topic
    #: duplicates whose value differs from the sample kept (a re-send carries the same value)
    conflicts: int = 0

    @property
    def samples(self) -> int:
        return int(self.indices.size)

    @property
    def index_range(self) -> tuple[int, int] | None:
        return (int(self.indices[0]), int(self.indices[-1])) if self.indices.size else None

    def dense(self, start: int | None = None, stop: int | None = None) -> np.ndarray:
        """Values on the index grid [start, stop) with NaN where a sample is missing."""
        if not self.indices.size:
            return np.zeros(0)
        lo = int(self.indices[0]) if start is None else int(start)
        hi = int(self.indices[-1]) + 1 if stop is None else int(stop)
        out = np.full(max(0, hi - lo), np.nan)
        sel = (self.indices >= lo) & (self.indices < hi)
        out[self.indices[sel] - lo] = self.values[sel]
        return out


@dataclass
class ModelSeries:
    """Identified plant models in the bag: one row per message (k, n, m, theta)."""

    topic: str
    frames: list


def _bag_dir(path) -> Path:
    p = Path(os.fspath(path))
    if not p.exists():
        raise BagError(f'{p}: no such bag (file or directory does not exist)')
    return p


def _load_metadata(bagdir: Path) -> dict:
    import yaml

    meta = bagdir / 'metadata.yaml'
    if not meta.is_file():
        raise BagError(f'{meta}: missing (not a rosbag2 bag directory)')
    try:
        doc = yaml.safe_load(meta.read_text(encoding='utf-8'))
        info = doc['rosbag2_bagfile_information']
        if not isinstance(info, dict):
            raise TypeError('not a mapping')
        return info
    except (yaml.YAMLError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise BagError(f'{meta}: not valid rosbag2 metadata ({type(exc).__name__}: '
                       f'{_one_line(exc)})') from None


def _one_line(exc) -> str:
    text = ' '.join(str(exc).split())
    return text[:300] if text else type(exc).__name__


def _diagnose(bagdir: Path, exc: BaseException) -> BagError:
    """Find which file of a bag is broken and say so in one line."""
    from rosbags.rosbag2 import Reader

    if bagdir.is_file():
        return BagError(f'{bagdir}: cannot read bag ({_one_line(exc)})')
    try:
        info = _load_metadata(bagdir)
    except BagError as err:
        return err
    files = info.get('relative_file_paths') or []
    for rel in files:
        f = bagdir / Path(str(rel)).name
        if not f.is_file():
            return BagError(f'{f}: storage file listed in metadata.yaml is missing')
        try:
            with Reader(f) as reader:
                for _ in reader.messages():
                    pass
        except Exception as err:  # noqa: BLE001 - rosbags raises many kinds on corrupt files
            return BagError(f'{f}: truncated or corrupt storage file ({_one_line(err)})')
    return BagError(f'{bagdir}: cannot read bag ({_one_line(exc)})')


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_KILTED)


def _open_reader(bagdir: Path):
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([bagdir], default_typestore=_typestore())
        reader.open()
    except Exception as exc:  # noqa: BLE001
        raise _diagnose(bagdir, exc) from None
    return reader


def open_summary(path) -> BagSummary:
    """Read a bag's metadata (and open its storage files to check they are readable)."""
    bagdir = _bag_dir(path)
    reader = _open_reader(bagdir)
    try:
        return _summary(bagdir, reader)
    finally:
        reader.close()


def _summary(bagdir: Path, reader) -> BagSummary:
    topics = {}
    for name, info in sorted(reader.topics.items()):
        topics[name] = TopicSummary(name, info.msgtype or '?', int(info.msgcount))
    custom, storage, files = {}, '?', []
    if bagdir.is_dir():
        meta = _load_metadata(bagdir)
        custom = dict(meta.get('custom_data') or {})
        storage = str(meta.get('storage_identifier', '?'))
        files = [str(x) for x in meta.get('relative_file_paths') or []]
    else:
        storage = {'.mcap': 'mcap', '.db3': 'sqlite3'}.get(bagdir.suffix, '?')
        files = [bagdir.name]
    suite = {}
    raw = custom.get(SUITE_KEY)
    if isinstance(raw, str):
        try:
            parsed = json.loads(raw)
            suite = parsed if isinstance(parsed, dict) else {}
        except ValueError:
            suite = {}
    count = int(reader.message_count)
    start = int(reader.start_time) if count else 0
    duration = int(reader.duration) if count else 0
    return BagSummary(bagdir, storage, files, topics, count, start, duration, custom, suite)


def resolve_topic(topics, wanted: str) -> str:
    """Match ``wanted`` against the bag's topic names: exact, with a leading '/', or the unique
    topic ending in ``/wanted`` (so ``plant/y`` finds ``/ns/plant/y``). Raises KeyError listing
    the bag's topics."""
    names = sorted(topics)
    if wanted in names:
        return wanted
    absolute = '/' + wanted.lstrip('/')
    if absolute in names:
        return absolute
    tail = '/' + wanted.strip('/')
    matches = [n for n in names if n.endswith(tail)]
    if len(matches) == 1:
        return matches[0]
    listing = ', '.join(f'{n}' for n in names) or '(none)'
    if len(matches) > 1:
        raise KeyError(f'topic {wanted!r} is ambiguous: {", ".join(matches)}')
    raise KeyError(f'topic {wanted!r} is not in the bag; the bag has: {listing}')


def _frame(reader, conn, raw):
    """``(k0 or None, little-endian float64 bytes, count)`` of one float message.

    This suite's frames (a ``Float64MultiArray`` whose first label is ``k0=…``) are decoded from
    the CDR bytes (:mod:`anc_msgs_py.cdr`; ValueError for a malformed frame); other float
    messages go through rosbags' deserializer and have no index (None).
    """
    k0: int | None
    if conn.msgtype == 'std_msgs/msg/Float64MultiArray':
        head = cdr.sample_frame(raw)
        if head is not None:
            k0, off, count = head
            return k0, memoryview(raw)[off:off + 8 * count], count
        dims, data_offset, values = cdr.deserialize(raw)
        k0 = None
        if dims and str(dims[0][0]).startswith('k0='):
            k0 = cdr.check_sample(dims, data_offset, values.size)
        return k0, values.astype('<f8').tobytes(), values.size
    msg = reader.deserialize(raw, conn.msgtype)
    if conn.msgtype in ('std_msgs/msg/Float64', 'std_msgs/msg/Float32'):
        values = np.array([float(msg.data)])
    else:
        values = np.asarray(msg.data, dtype=np.float64).ravel()
    return None, values.astype('<f8').tobytes(), values.size


def _finish(topic, msgtype, messages, ks, ns, chunks, ts, malformed, labelled) -> Series:
    if ks:
        sizes = np.asarray(ns, dtype=np.int64)
        starts = np.asarray(ks, dtype=np.int64)
        total = int(sizes.sum())
        first = np.repeat(np.cumsum(sizes) - sizes, sizes)
        idx = np.repeat(starts, sizes) + (np.arange(total, dtype=np.int64) - first)
        val = np.frombuffer(b''.join(chunks), dtype='<f8').astype(np.float64)
        stm = np.repeat(np.asarray(ts, dtype=np.int64), sizes)
        span = int(max(ts) - min(ts))
    else:
        span = 0
        idx, val, stm = np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    # stable sort by index keeps arrival order among duplicates: first wins
    order = np.argsort(idx, kind='stable')
    idx, val, stm = idx[order], val[order], stm[order]
    keep = np.ones(idx.size, dtype=bool)
    conflicts = 0
    if idx.size:
        keep[1:] = idx[1:] != idx[:-1]
        # each duplicate against the sample kept for its index (the first of its run)
        kept = val[np.maximum.accumulate(np.where(keep, np.arange(idx.size), 0))]
        same = (val == kept) | (np.isnan(val) & np.isnan(kept))
        conflicts = int(np.count_nonzero(~keep & ~same))
    duplicates = int(idx.size - keep.sum())
    idx, val, stm = idx[keep], val[keep], stm[keep]
    gaps, runs, first_gaps = 0, 0, []
    if idx.size > 1:
        step = np.diff(idx)
        holes = np.flatnonzero(step > 1)
        gaps = int((step[holes] - 1).sum())
        runs = int(holes.size)
        first_gaps = [(int(idx[h]) + 1, int(idx[h + 1]) - 1) for h in holes[:10]]
    return Series(topic, msgtype, messages, idx, val, stm, duplicates, gaps, runs, malformed,
                  labelled, first_gaps, span, conflicts)


def read_series(reader, topic: str) -> Series:
    """Decode one float topic of an open AnyReader into a :class:`Series`."""
    return read_series_many(reader, [topic])[topic]


def _not_float(topic: str, msgtype: str) -> str:
    return f'topic {topic} has type {msgtype}, not a float type ({", ".join(FLOAT_TYPES)})'


class _Accum:
    """One topic's messages as they are read (see :func:`read_series_many`)."""

    __slots__ = ('ks', 'ns', 'chunks', 'ts', 'messages', 'malformed', 'order', 'labelled')

    def __init__(self):
        self.ks, self.ns, self.chunks, self.ts = [], [], [], []
        self.messages = self.malformed = self.order = 0
        self.labelled = True


def read_series_many(reader, topics) -> dict:
    """Decode float topics of an open AnyReader into :class:`Series` by topic, in one pass over
    the bag's messages (BagError, before anything is read, for a topic that is not of a float
    type)."""
    by_id, accs, types, conns = {}, {}, {}, []
    for topic in dict.fromkeys(topics):
        mine = [c for c in reader.connections if c.topic == topic]
        msgtype = mine[0].msgtype if mine else '?'
        if msgtype not in FLOAT_TYPES:
            raise BagError(_not_float(topic, msgtype))
        accs[topic], types[topic] = _Accum(), msgtype
        for c in mine:
            by_id[id(c)] = accs[topic]
        conns += mine
    if conns:
        for conn, stamp, raw in reader.messages(connections=conns):
            a = by_id[id(conn)]
            a.messages += 1
            try:
                k0, data, n = _frame(reader, conn, raw)
            except Exception:  # noqa: BLE001 - malformed frame or undecodable bytes
                a.malformed += 1
                continue
            if k0 is None:
                a.labelled = False
                k0 = a.order
            a.order += n
            a.ks.append(k0)
            a.ns.append(n)
            a.chunks.append(data)
            a.ts.append(stamp)
    return {t: _finish(t, types[t], a.messages, a.ks, a.ns, a.chunks, a.ts, a.malformed,
                       a.labelled) for t, a in accs.items()}


def read_models(reader, topic: str) -> ModelSeries:
    """Decode the plant-model messages of ``topic`` (``anc_msgs_py.decode_model_bytes``)."""
    import anc_msgs_py

    conns = [c for c in reader.connections if c.topic == topic]
    frames = []
    for _conn, _stamp, raw in reader.messages(connections=conns):
        try:
            frames.append(anc_msgs_py.decode_model_bytes(raw))
        except ValueError:
            continue
    return ModelSeries(topic, frames)


@dataclass
class BagData:
    """A read bag: its summary, decoded float series and model frames by topic name."""

    summary: BagSummary
    series: dict
    models: dict
    skipped: dict


def read_bag(path, topics=None, models: bool = True, skip_missing: bool = False) -> BagData:
    """Open a bag and decode its float topics.

    Parameters
    ----------
    path : str or os.PathLike
        Bag directory (with ``metadata.yaml``) or a single ``.mcap`` / ``.db3`` file.
    topics : iterable of str, optional
        Topics to decode (resolved with :func:`resolve_topic`); default every float topic.
    models : bool
        Also decode ``Float64MultiArray`` topics whose frames are plant models (n, m dims).
    skip_missing : bool
        Leave out requested ``topics`` the bag does not have (default: a BagError).

    Raises
    ------
    BagError
        The bag is missing, truncated or corrupt (message names the file), or a requested topic
        is absent (message lists the bag's topics).
    """
    bagdir = _bag_dir(path)
    reader = _open_reader(bagdir)
    try:
        summary = _summary(bagdir, reader)
        if topics is None:
            wanted = [n for n, t in summary.topics.items() if t.msgtype in FLOAT_TYPES]
        else:
            wanted = []
            for t in topics:
                try:
                    wanted.append(resolve_topic(summary.topics, t))
                except KeyError as exc:
                    if not skip_missing:
                        raise BagError(f'{bagdir}: {exc.args[0]}') from None
        series: dict[str, Series] = {}
        model_frames: dict[str, ModelSeries] = {}
        skipped: dict[str, str] = {}
        try:
            floats = []
            for name in wanted:
                msgtype = summary.topics[name].msgtype
                if models and name.endswith('/model') \
                        and msgtype == 'std_msgs/msg/Float64MultiArray':
                    model_frames[name] = read_models(reader, name)
                elif msgtype in FLOAT_TYPES:
                    floats.append(name)
                elif topics is not None:
                    raise BagError(f'{bagdir}: {_not_float(name, msgtype)}')
                else:
                    skipped[name] = _not_float(name, msgtype)
            try:
                decoded = read_series_many(reader, floats)     # one pass over the messages
            except BagError as exc:
                raise BagError(f'{bagdir}: {exc}') from None
            series.update((name, decoded[name]) for name in wanted if name in decoded)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - corrupt storage surfaces while iterating
            raise _diagnose(bagdir, exc) from None
        return BagData(summary, series, model_frames, skipped)
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass
