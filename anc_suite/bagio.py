"""Crash-safe segmented rosbag2 writing and bag reading helpers (no rclpy import).

Writing
-------
:class:`SegmentedBagWriter` writes a standard rosbag2 *split* bag with the pure-Python ``rosbags``
library: one directory, several storage files ``<bag>_<i>.mcap`` (or ``.db3``) and one
``metadata.yaml`` that lists every closed segment. Each segment is written by a ``rosbags``
``Writer`` into a staging directory (``<bag>/.staging/<bag>_<i>/``); when the segment is closed its
storage file is moved into the bag directory and the bag's ``metadata.yaml`` is rewritten
atomically (temporary file + ``os.replace``). A process killed at any moment therefore leaves a bag
that opens in ``rosbags.highlevel.AnyReader`` and holds every message of every closed segment; only
the open segment (at most one split period of data) is lost.

Reading
-------
:func:`read_bag` opens a bag (a directory with ``metadata.yaml``, split or not, mcap or sqlite3)
with the stock typestore and decodes float topics into per-topic sample series
(:class:`Series`): this suite's ``Float64MultiArray`` frames (``k0=<index>`` label) and plain
``std_msgs/msg/Float64`` / ``Float32`` / ``Float64MultiArray`` / ``Float32MultiArray`` (whose
samples are indexed in message order). Duplicated sample indices are dropped (first wins) and
counted, as are gaps. Every failure a user can cause raises :class:`BagError` with a one-line
message that names the offending file.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import time
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path

import numpy as np

__all__ = [
    'SUITE_KEY', 'STORAGES', 'BagError', 'TopicSpec', 'SegmentedBagWriter', 'BagSummary', 'Series',
    'ModelSeries', 'open_summary', 'read_bag', 'read_series', 'read_models', 'resolve_topic',
    'suite_metadata', 'check_output_path', 'default_bag_name',
]

#: key of this suite's entry in the rosbag2 ``custom_data`` mapping (value: a JSON object)
SUITE_KEY = 'anc_suite'
#: storage plugins supported for writing
STORAGES = ('mcap', 'sqlite3')
_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
_BAG_VERSION = 9
_STAGING = '.staging'
_NAME_OK = re.compile(r'[A-Za-z0-9._+-]+\Z')


class BagError(Exception):
    """A bag cannot be written or read; the message names the file and the reason (one line)."""


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSpec:
    """A topic to record.

    Parameters
    ----------
    name : str
        Absolute topic name (``/plant/y``).
    msgtype : str
        ROS message type, e.g. ``std_msgs/msg/Float64MultiArray``.
    qos : tuple of rosbags.interfaces.Qos
        The QoS profiles offered by the topic's publishers (may be empty).
    """

    name: str
    msgtype: str
    qos: tuple = ()


def default_bag_name(prefix: str = 'anc_bag') -> str:
    """A new bag name with a UTC timestamp, ``<prefix>_YYYYmmdd-HHMMSS``."""
    return f'{prefix}_{time.strftime("%Y%m%d-%H%M%S", time.gmtime())}'


def _looks_like_bag(path: Path) -> bool:
    """True for a directory that holds only rosbag2 files (what ``overwrite`` may delete)."""
    if not path.is_dir():
        return False
    entries = list(path.iterdir())
    if not entries:
        return True
    allowed = {'.mcap', '.db3', '.yaml', '.tmp', '.zstd', '.db3-journal', '.db3-wal', '.db3-shm'}
    return (path / 'metadata.yaml').is_file() and all(
        e.name == _STAGING or (e.is_file() and (e.suffix in allowed or e.name.endswith('.yaml.tmp')))
        for e in entries)


def check_output_path(output, overwrite: bool = False) -> Path:
    """Validate a bag output path (no evaluation of its text) and return it as a Path.

    Parameters
    ----------
    output : str or os.PathLike
        Directory to create. Its last component may contain only letters, digits and ``._+-``.
        Missing parent directories are created with it; the nearest existing one must be a
        writable directory.
    overwrite : bool
        Allow replacing an existing *bag* (a directory holding only rosbag2 files). Any other
        existing path is never replaced.

    Raises
    ------
    ValueError
        If the path is empty, has an invalid name, cannot be created (a parent is a file or not
        writable), or it exists and may not be replaced.
    """
    text = os.fspath(output)
    if not isinstance(text, str) or not text.strip():
        raise ValueError('output must be a non-empty path')
    if '\x00' in text:
        raise ValueError('output must not contain NUL characters')
    path = Path(text).expanduser()
    if not _NAME_OK.match(path.name) or path.name in ('.', '..'):
        raise ValueError(f'output: bag directory name {path.name!r} may contain only letters, digits '
                         f'and . _ + -')
    parent = path.parent if str(path.parent) else Path('.')
    existing = parent
    while not (existing.exists() or existing.is_symlink()) and existing != existing.parent:
        existing = existing.parent            # missing parents are created with the bag
    if not existing.is_dir():
        raise ValueError(f'output: {str(existing)!r} is not a directory, so {str(path)!r} cannot '
                         f'be created')
    if not os.access(existing, os.W_OK | os.X_OK):
        what = 'parent directory' if existing == parent else 'directory'
        raise ValueError(f'output: {what} {str(existing)!r} is not writable')
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise ValueError(f'output: {str(path)!r} exists; refusing to overwrite it (set overwrite: true '
                             f'to replace an existing bag)')
        if path.is_symlink() or not _looks_like_bag(path):
            raise ValueError(f'output: {str(path)!r} exists and is not a rosbag2 bag; not replacing it')
    return path


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, text: str, fsync: bool) -> None:
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(text)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    if fsync:
        _fsync_dir(path.parent)


_MCAP_MESSAGE = struct.Struct('<BQHIQQ')   # op 0x05, record length, channel, sequence, log/publish time
_MCAP_CHUNK_LIMIT = 2**20                   # rosbags' McapWriter closes a chunk above 1 MiB
_SQL_INSERT = 'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)'


def _fast_batch(writer, conn, items):
    """Write a batch of one connection straight into rosbags' storage writer.

    Produces exactly the bytes of ``Writer.write`` called per message (tested byte for byte against
    it), at a fraction of the per-message cost. Returns ``(min ts, max ts)``, or None when the
    storage is not one whose internals this knows (then the caller uses the public API).
    """
    from rosbags.rosbag2.enums import CompressionMode

    storage = writer.storage
    kind = type(storage).__name__
    if writer.compression_mode != CompressionMode.NONE:
        return None
    cid = conn.id
    if kind == 'McapWriter' and all(hasattr(storage, a) for a in
                                    ('chunk', 'close_chunk', 'channel_stats', 'message_start_time')):
        pack = _MCAP_MESSAGE.pack
        chunk = storage.chunk
        bio, offsets = chunk.bio, chunk.msgs[cid]
        write, tell, append = bio.write, bio.tell, offsets.append
        lo, hi = chunk.message_start_time, chunk.message_end_time
        blo, bhi = 2**63 - 1, 0
        for ts, data in items:
            if ts < lo:
                lo = ts
            if ts > hi:
                hi = ts
            if ts < blo:
                blo = ts
            if ts > bhi:
                bhi = ts
            append((ts, tell()))
            write(pack(5, 22 + len(data), cid, 0, ts, ts))
            write(data)
            if tell() > _MCAP_CHUNK_LIMIT:
                chunk.message_start_time, chunk.message_end_time = lo, hi
                storage.close_chunk()
                chunk = storage.chunk
                bio, offsets = chunk.bio, chunk.msgs[cid]
                write, tell, append = bio.write, bio.tell, offsets.append
                lo, hi = chunk.message_start_time, chunk.message_end_time
        chunk.message_start_time, chunk.message_end_time = lo, hi
        storage.message_start_time = min(storage.message_start_time, blo)
        storage.message_end_time = max(storage.message_end_time, bhi)
        storage.channel_stats[cid] += len(items)
    elif kind == 'Sqlite3Writer' and hasattr(storage, 'cursor'):
        storage.cursor.executemany(_SQL_INSERT, [(cid, ts, data) for ts, data in items])
        blo = min(ts for ts, _ in items)
        bhi = max(ts for ts, _ in items)
    else:
        return None
    writer.counts[cid] += len(items)
    writer.min_timestamp = min(writer.min_timestamp, blo)
    writer.max_timestamp = max(writer.max_timestamp, bhi)
    return blo, bhi


_RUAMEL = []


def _ruamel_safe():
    """rosbags' YAML emitter settings (``YAML(typ='safe')``, block style), built once."""
    if not _RUAMEL:
        from ruamel.yaml import YAML

        yml = YAML(typ='safe')
        yml.default_flow_style = False
        _RUAMEL.append(yml)
    return _RUAMEL[0]


def _fast_add_connection(writer, spec, typestore, cache: dict):
    """``writer.add_connection(spec.name, spec.msgtype, typestore=…, serialization_format='cdr',
    offered_qos_profiles=spec.qos)`` with the message definition, its hash and the QoS YAML
    computed once per topic (``cache``) instead of once per segment: rosbags builds a fresh
    ruamel.yaml emitter for every connection, ≈ 1 ms of interpreter time each. The storage file
    is the same (``test_bag.py`` compares segments byte for byte). Returns None, doing nothing,
    when the writer is not one whose internals this knows (the caller uses the public API).
    """
    try:
        from rosbags.interfaces import (
            Connection,
            ConnectionExtRosbag2,
            MessageDefinition,
            MessageDefinitionFormat,
        )
        from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9
    except ImportError:
        return None
    storage = getattr(writer, 'storage', None)
    if storage is None or not all(hasattr(writer, a) for a in
                                  ('version', 'connections', 'counts', 'added_types')):
        return None
    key = (spec.name, spec.msgtype, tuple(spec.qos), writer.version)
    got = cache.get(key)
    if got is None:
        msgdef, _ = typestore.generate_msgdef(spec.msgtype, ros_version=2)
        rihs01 = typestore.hash_rihs01(spec.msgtype)
        fmt = (MessageDefinitionFormat.IDL if msgdef.startswith('=' * 80 + '\nIDL: ')
               else MessageDefinitionFormat.MSG)
        dump_qos = dump_qos_v9 if writer.version >= 9 else dump_qos_v8
        dumped = dump_qos(list(spec.qos))
        if not isinstance(dumped, str):
            out = StringIO()
            _ruamel_safe().dump(dumped, out)
            dumped = out.getvalue().strip()
        got = cache[key] = (MessageDefinition(fmt, msgdef), rihs01, dumped)
    msgdef, rihs01, dumped = got
    ext = ConnectionExtRosbag2(serialization_format='cdr', offered_qos_profiles=list(spec.qos))
    for conn in writer.connections:
        if conn.topic == spec.name and conn.msgtype == spec.msgtype and conn.ext == ext:
            return None                      # rosbags refuses a duplicate: let it say so
    connection = Connection(id=len(writer.connections) + 1, topic=spec.name, msgtype=spec.msgtype,
                            msgdef=msgdef, digest=rihs01, msgcount=0, ext=ext, owner=writer)
    if spec.msgtype not in writer.added_types:
        storage.add_msgtype(connection)
        writer.added_types.add(spec.msgtype)
    storage.add_connection(connection, dumped)
    writer.connections.append(connection)
    writer.counts[connection.id] = 0
    return connection


#: stand-ins for the numbers and the file name of a segment's metadata in its cached YAML text:
#: 31-digit integers (no number of a real segment has as many digits) and a plain file name
_META_INT = 10**30
_META_NAME = 'ancsegmentnamesentinel.mcap'
_PLAIN_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_.+-]*')


def _segment_metadata_text(info: dict, cache: dict | None) -> str:
    """ruamel.yaml's text of a segment's metadata ``info`` (as rosbags emits it).

    With ``cache``: the text is emitted once per bag with stand-ins for the values that change
    from segment to segment (counts, times, file name), checked once against a full emission, and
    then filled in by text replacement (≈ 0.1 ms instead of ≈ 8 ms). Numbers and a plain file
    name are single tokens in block style, so no layout depends on their values.
    """
    def emit(obj) -> str:
        out = StringIO()
        _ruamel_safe().dump(obj, out)
        return out.getvalue().strip()

    name = info['relative_file_paths'][0]
    if cache is None or not _PLAIN_NAME.fullmatch(name):
        return emit(info)
    topics = info['topics_with_message_count']
    key = (info['version'], info['storage_identifier'], repr(info['custom_data']),
           tuple(repr(t['topic_metadata']) for t in topics), name.rsplit('.', 1)[-1])
    values = [info['duration']['nanoseconds'], info['starting_time']['nanoseconds_since_epoch'],
              info['message_count']] + [t['message_count'] for t in topics]
    template = cache.get(key)
    if template is None:
        stand = dict(info)
        stand['relative_file_paths'] = [_META_NAME]
        stand['duration'] = {'nanoseconds': _META_INT}
        stand['starting_time'] = {'nanoseconds_since_epoch': _META_INT + 1}
        stand['message_count'] = _META_INT + 2
        stand['topics_with_message_count'] = [
            {**t, 'message_count': _META_INT + 3 + i} for i, t in enumerate(topics)]
        stand['files'] = [{'path': _META_NAME,
                           'starting_time': {'nanoseconds_since_epoch': _META_INT + 1},
                           'duration': {'nanoseconds': _META_INT},
                           'message_count': _META_INT + 2}]
        template = emit(stand)
        exact = emit(info)
        if _fill(template, name, values) != exact:
            cache[key] = False               # does not hold for this bag: always emit in full
            return exact
        cache[key] = template
        return exact
    if template is False:
        return emit(info)
    return _fill(template, name, values)


def _fill(template: str, name: str, values: list) -> str:
    # all stand-ins have 31 digits: none is part of another, none of a real value
    for i in range(len(values) - 1, -1, -1):
        template = template.replace(str(_META_INT + i), str(values[i]))
    return template.replace(_META_NAME, name)


def _fast_close(writer, cache: dict | None = None) -> bool:
    """``writer.close()`` for a segment: the same storage file, without rosbags' per-bag
    ``metadata.yaml`` (a segment's staging directory is deleted; the bag's own metadata is written
    by :class:`SegmentedBagWriter`): rosbags emits that text a second time with ruamel.yaml's
    pure-Python emitter, milliseconds per segment in the interpreter lock. The metadata the
    storage file embeds is the same text as rosbags' (``test_bag.py`` compares the files byte for
    byte). Returns False, doing nothing, when the writer is not one this knows (caller:
    ``close()``).
    """
    from rosbags.rosbag2.enums import CompressionMode
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9
    from rosbags.rosbag2.writer import ConnectionExtRosbag2

    storage = getattr(writer, 'storage', None)
    if (storage is None or writer.compression_mode != CompressionMode.NONE
            or not all(hasattr(writer, a) for a in ('version', 'storage_plugin', 'connections',
                                                     'counts', 'min_timestamp', 'max_timestamp',
                                                     'custom_data'))):
        return False
    duration = max(0, writer.max_timestamp - writer.min_timestamp)
    start = writer.min_timestamp
    count = sum(writer.counts.values())
    dump_qos = dump_qos_v9 if writer.version >= 9 else dump_qos_v8
    name = storage.path.name
    info = {
        'version': writer.version,
        'storage_identifier': writer.storage_plugin.name.lower(),
        'relative_file_paths': [name],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': x.topic, 'type': x.msgtype,
                                'serialization_format': x.ext.serialization_format,
                                'offered_qos_profiles': dump_qos(x.ext.offered_qos_profiles),
                                'type_description_hash': x.digest},
             'message_count': writer.counts[x.id]}
            for x in writer.connections if isinstance(x.ext, ConnectionExtRosbag2)],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': writer.custom_data or None,
        'ros_distro': 'rosbags',
    }
    storage.close(writer.version, _segment_metadata_text(info, cache))
    writer.storage = None
    return True


@dataclass
class _Segment:
    path: str
    start: int
    end: int
    count: int
    counts: dict


class SegmentedBagWriter:
    """Write a rosbag2 split bag whose closed segments survive a crash of the writing process.

    Parameters
    ----------
    path : str or os.PathLike
        Bag directory to create (checked by :func:`check_output_path`).
    storage : {'mcap', 'sqlite3'}
        rosbag2 storage plugin of the segment files.
    custom_data : dict of str to str, optional
        rosbag2 ``custom_data`` written into ``metadata.yaml`` (string keys and values).
    overwrite : bool
        Replace an existing bag at ``path`` (never any other existing path).
    fsync : bool
        fsync each closed segment and each metadata rewrite (survives power loss as well as a
        killed process).
    typestore : rosbags Typestore, optional
        Provides the message definitions (default: the stock ROS 2 Kilted typestore).

    Notes
    -----
    Not thread-safe: one thread owns the writer. Call :meth:`write` for each message,
    :meth:`split` to close the open segment (the recorder does so every ``split_every_s``) and
    :meth:`close` at the end. A topic's connection (type, offered QoS) is fixed by the first
    :meth:`add_topic`.
    """

    def __init__(self, path, *, storage: str = 'mcap', custom_data: dict | None = None,
                 overwrite: bool = False, fsync: bool = True, typestore=None):
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.typesys import Stores, get_typestore

        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        self.path = check_output_path(path, overwrite)
        self.storage = storage
        self._plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.custom_data = {}
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ValueError('custom_data must map strings to strings')
            self.custom_data[key] = value
        self.fsync = bool(fsync)
        self.typestore = typestore if typestore is not None else get_typestore(Stores.ROS2_KILTED)
        self.topics: dict[str, TopicSpec] = {}
        self.segments: list[_Segment] = []
        self._writer = None
        self._conns: dict[str, object] = {}
        self._seg_counts: dict[str, int] = {}
        self._seg_start = 2**63 - 1
        self._seg_end = 0
        self._seg_opened = 0.0
        self._created_ns = time.time_ns()
        self._closed = False
        #: per topic: what rosbags' add_connection derives (message definition, hash, QoS YAML),
        #: computed once instead of once per segment; per bag: the segment metadata template
        self._conn_cache: dict = {}
        self._meta_cache: dict = {}
        if self.path.exists():
            shutil.rmtree(self.path)
        self.path.parent.mkdir(mode=0o755, parents=True, exist_ok=True)
        self.path.mkdir(mode=0o755)
        (self.path / _STAGING).mkdir()
        self._write_metadata()

    # -- topics and messages -----------------------------------------------------------------
    def add_topic(self, spec: TopicSpec) -> None:
        """Register a topic (idempotent for the same name; the first spec wins)."""
        if spec.name in self.topics:
            return
        if spec.msgtype not in self.typestore.types:
            raise ValueError(f'message type {spec.msgtype!r} is not in the typestore')
        self.topics[spec.name] = spec
        if self._writer is not None:
            self._add_connection(spec)

    def _add_connection(self, spec: TopicSpec) -> None:
        conn = _fast_add_connection(self._writer, spec, self.typestore, self._conn_cache)
        if conn is None:                     # writer internals not known: the public API
            conn = self._writer.add_connection(
                spec.name, spec.msgtype, typestore=self.typestore, serialization_format='cdr',
                offered_qos_profiles=list(spec.qos))
        self._conns[spec.name] = conn
        self._seg_counts[spec.name] = 0

    def _open_segment(self) -> None:
        from rosbags.rosbag2 import Writer

        name = f'{self.path.name}_{len(self.segments)}'
        staging = self.path / _STAGING / name
        if staging.exists():
            shutil.rmtree(staging)
        writer = Writer(staging, version=_BAG_VERSION, storage_plugin=self._plugin)
        writer.open()
        self._writer = writer
        self._conns = {}
        self._seg_counts = {}
        self._seg_start, self._seg_end = 2**63 - 1, 0
        self._seg_opened = time.monotonic()
        for spec in self.topics.values():
            self._add_connection(spec)

    @property
    def segment_age_s(self) -> float:
        """Seconds since the open segment was opened (0 when none is open)."""
        return time.monotonic() - self._seg_opened if self._writer is not None else 0.0

    def _connection(self, topic: str):
        """The open segment's connection of ``topic`` (opening a segment if none is open)."""
        if self._closed:
            raise BagError(f'{self.path}: bag is closed')
        if self._writer is None:
            self._open_segment()
        conn = self._conns.get(topic)
        if conn is None:
            raise ValueError(f'topic {topic!r} was not added to the bag')
        return conn

    def write(self, topic: str, timestamp_ns: int, data) -> None:
        """Append one serialized (CDR) message of a registered topic to the open segment."""
        conn = self._connection(topic)
        self._writer.write(conn, timestamp_ns, data)
        self._seg_counts[topic] += 1
        if timestamp_ns < self._seg_start:
            self._seg_start = timestamp_ns
        if timestamp_ns > self._seg_end:
            self._seg_end = timestamp_ns

    def write_batch(self, topic: str, items) -> None:
        """Append ``(timestamp_ns, data)`` pairs of one topic."""
        conn = self._connection(topic)
        items = items if isinstance(items, list) else list(items)
        if not items:
            return
        fast = _fast_batch(self._writer, conn, items)
        if fast is None:
            write = self._writer.write
            lo, hi = self._seg_start, self._seg_end
            for ts, data in items:
                write(conn, ts, data)
                if ts < lo:
                    lo = ts
                if ts > hi:
                    hi = ts
        else:
            lo, hi = min(self._seg_start, fast[0]), max(self._seg_end, fast[1])
        self._seg_start, self._seg_end = lo, hi
        self._seg_counts[topic] += len(items)

    @property
    def message_count(self) -> int:
        """Messages in closed segments plus the open one."""
        return sum(s.count for s in self.segments) + sum(self._seg_counts.values())

    # -- segments ----------------------------------------------------------------------------
    def split(self) -> bool:
        """Close the open segment (if it holds messages), move it into the bag and rewrite the
        metadata. Returns True if a segment was closed."""
        writer = self._writer
        if writer is None:
            return False
        count = sum(self._seg_counts.values())
        if count == 0:
            return False
        self._writer = None
        if not _fast_close(writer, self._meta_cache):
            writer.close()
        staging = writer.path
        suffix = _SUFFIX[self.storage]
        src = staging / f'{staging.name}{suffix}'
        dst = self.path / src.name
        if self.fsync:
            with open(src, 'rb') as fh:
                os.fsync(fh.fileno())
        os.replace(src, dst)
        shutil.rmtree(staging, ignore_errors=True)
        self.segments.append(_Segment(dst.name, self._seg_start, self._seg_end, count,
                                      dict(self._seg_counts)))
        self._seg_counts = {}
        self._write_metadata()
        return True

    def close(self) -> None:
        """Close the open segment and write the final metadata (idempotent)."""
        if self._closed:
            return
        self.split()
        if self._writer is not None:        # an open segment with no messages
            self._writer.abort()
            self._writer = None
        self._closed = True
        if not self.segments:
            # an empty bag still gets one (empty) storage file so every rosbag2 tool opens it
            self._open_segment()
            writer, self._writer = self._writer, None
            writer.close()
            src = writer.path / f'{writer.path.name}{_SUFFIX[self.storage]}'
            os.replace(src, self.path / src.name)
            self.segments.append(_Segment(src.name, self._created_ns, self._created_ns, 0, {}))
        shutil.rmtree(self.path / _STAGING, ignore_errors=True)
        self._write_metadata()

    def abort(self) -> None:
        """Drop the open segment without writing it (the closed ones stay readable)."""
        if self._writer is not None:
            try:
                self._writer.abort()
            finally:
                self._writer = None
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    # -- metadata ----------------------------------------------------------------------------
    def metadata(self) -> dict:
        """The ``rosbag2_bagfile_information`` mapping for the closed segments."""
        from rosbags.rosbag2.metadata import dump_qos_v9

        segs = [s for s in self.segments]
        count = sum(s.count for s in segs)
        nonempty = [s for s in segs if s.count]
        start = min((s.start for s in nonempty), default=self._created_ns)
        end = max((s.end for s in nonempty), default=start)
        totals = {name: sum(s.counts.get(name, 0) for s in segs) for name in self.topics}
        topics = []
        for name, spec in self.topics.items():
            topics.append({
                'topic_metadata': {
                    'name': name,
                    'type': spec.msgtype,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': dump_qos_v9(list(spec.qos)),
                    'type_description_hash': self.typestore.hash_rihs01(spec.msgtype),
                },
                'message_count': totals[name],
            })
        return {
            'version': _BAG_VERSION,
            'storage_identifier': self.storage,
            'relative_file_paths': [s.path for s in segs],
            'duration': {'nanoseconds': max(0, end - start)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'files': [{
                'path': s.path,
                'starting_time': {'nanoseconds_since_epoch': s.start if s.count else start},
                'duration': {'nanoseconds': max(0, s.end - s.start) if s.count else 0},
                'message_count': s.count,
            } for s in segs],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': 'rosbags',
        }

    def _write_metadata(self) -> None:
        import yaml

        out = StringIO()
        # libyaml's emitter when present (the pure-Python one costs ms per rewrite, in the GIL)
        dumper = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
        yaml.dump({'rosbag2_bagfile_information': self.metadata()}, out, Dumper=dumper,
                  default_flow_style=False, sort_keys=True)
        _atomic_write(self.path / 'metadata.yaml', out.getvalue(), self.fsync)


def suite_metadata(dt: float | None = None, plant: str | None = None, **extra) -> dict:
    """The ``custom_data`` entry this suite writes: ``{'anc_suite': '<json>'}``.

    Parameters
    ----------
    dt : float, optional
        Sample period (s), > 0.
    plant : str, optional
        Name of the simulated plant (isolator | magnetostrictive | duct), if known.
    extra
        Further JSON-serialisable items (run id, experiment, …).
    """
    info = {'format': 1}
    if dt is not None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be a finite number > 0 s, got {dt!r}')
        info['dt'] = float(dt)
    if plant:
        info['plant'] = str(plant)
    info.update({k: v for k, v in extra.items() if v not in (None, '')})
    return {SUITE_KEY: json.dumps(info, sort_keys=True)}


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------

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

    reader = AnyReader([bagdir], default_typestore=_typestore())
    try:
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


def _frame(msg, msgtype: str):
    """(k0 or None, values) of one deserialized float message."""
    import anc_msgs_py

    if msgtype in ('std_msgs/msg/Float64', 'std_msgs/msg/Float32'):
        return None, np.array([float(msg.data)])
    if msgtype == 'std_msgs/msg/Float64MultiArray':
        dims = list(msg.layout.dim)
        if dims and str(dims[0].label).startswith('k0='):
            k0, values = anc_msgs_py.decode(msg)       # raises ValueError for a malformed frame
            return k0, values
    return None, np.asarray(msg.data, dtype=np.float64).ravel()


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
    if idx.size:
        keep[1:] = idx[1:] != idx[:-1]
    duplicates = int(idx.size - keep.sum())
    idx, val, stm = idx[keep], val[keep], stm[keep]
    gaps, runs, first = 0, 0, []
    if idx.size > 1:
        step = np.diff(idx)
        holes = np.flatnonzero(step > 1)
        gaps = int((step[holes] - 1).sum())
        runs = int(holes.size)
        first = [(int(idx[h]) + 1, int(idx[h + 1]) - 1) for h in holes[:10]]
    return Series(topic, msgtype, messages, idx, val, stm, duplicates, gaps, runs, malformed,
                  labelled, first, span)


_U32 = struct.Struct('<I')
_FAST_LABEL = re.compile(rb'k0=(0|[1-9][0-9]{0,18})\Z')


def _fast_frame(raw):
    """Decode a little-endian CDR ``Float64MultiArray`` sample frame (one ``k0=`` dimension,
    data_offset 0, size = number of values) without building message objects.

    Returns ``(k0, count, little-endian float64 bytes)`` or None for anything else (the caller
    then takes the general path:
    the rosbags deserializer and ``anc_msgs_py.decode``, which also reports malformed frames).
    """
    mv = memoryview(raw)
    if len(mv) < 16 or mv[0] != 0 or mv[1] != 1:       # CDR_LE encapsulation only
        return None
    unpack = _U32.unpack_from
    try:
        if unpack(mv, 4)[0] != 1:
            return None
        slen = unpack(mv, 8)[0]
        pos = 12 + slen
        label = bytes(mv[12:pos - 1]) if slen else b''
        if not slen or mv[pos - 1] != 0:
            return None
        match = _FAST_LABEL.match(label)
        if match is None:
            return None
        pos = 4 + ((pos - 4 + 3) & ~3)
        size, _stride, offset, count = struct.unpack_from('<IIII', mv, pos)
        pos += 16
        if offset != 0 or size != count:
            return None
        pos = 4 + ((pos - 4 + 7) & ~7)
        if pos + 8 * count > len(mv):
            return None
        data = mv[pos:pos + 8 * count]
    except struct.error:
        return None
    k0 = int(match.group(1))
    if k0 > 2**63 - 1:
        return None
    return k0, count, data


def read_series(reader, topic: str) -> Series:
    """Decode one float topic of an open AnyReader into a :class:`Series`."""
    conns = [c for c in reader.connections if c.topic == topic]
    msgtype = conns[0].msgtype if conns else '?'
    if msgtype not in FLOAT_TYPES:
        raise BagError(f'topic {topic} has type {msgtype}, not a float type ({", ".join(FLOAT_TYPES)})')
    ks, ns, chunks, ts = [], [], [], []
    messages = malformed = 0
    order = 0
    labelled = True
    f64ma = 'std_msgs/msg/Float64MultiArray'
    for conn, stamp, raw in reader.messages(connections=conns):
        messages += 1
        fast = _fast_frame(raw) if conn.msgtype == f64ma else None
        if fast is not None:
            k0, n, data = fast
        else:
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                k0, values = _frame(msg, conn.msgtype)
            except Exception:  # noqa: BLE001 - malformed frame or undecodable bytes
                malformed += 1
                continue
            n = int(values.size)
            data = values.astype('<f8').tobytes()
            if k0 is None:
                labelled = False
                k0 = order
        order += n
        ks.append(k0)
        ns.append(n)
        chunks.append(data)
        ts.append(stamp)
    return _finish(topic, msgtype, messages, ks, ns, chunks, ts, malformed, labelled)


def read_models(reader, topic: str) -> ModelSeries:
    """Decode the plant-model messages of ``topic`` (``anc_msgs_py.decode_model``)."""
    import anc_msgs_py

    conns = [c for c in reader.connections if c.topic == topic]
    frames = []
    for conn, _stamp, raw in reader.messages(connections=conns):
        try:
            frames.append(anc_msgs_py.decode_model(reader.deserialize(raw, conn.msgtype)))
        except (ValueError, AttributeError):
            continue
    return ModelSeries(topic, frames)


@dataclass
class BagData:
    """A read bag: its summary, decoded float series and model frames by topic name."""

    summary: BagSummary
    series: dict
    models: dict
    skipped: dict


def read_bag(path, topics=None, models: bool = True) -> BagData:
    """Open a bag and decode its float topics.

    Parameters
    ----------
    path : str or os.PathLike
        Bag directory (with ``metadata.yaml``) or a single ``.mcap`` / ``.db3`` file.
    topics : iterable of str, optional
        Topics to decode (resolved with :func:`resolve_topic`); default every float topic.
    models : bool
        Also decode ``Float64MultiArray`` topics whose frames are plant models (n, m dims).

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
                    raise BagError(f'{bagdir}: {exc.args[0]}') from None
        series, model_frames, skipped = {}, {}, {}
        try:
            for name in wanted:
                if models and name.endswith('/model') \
                        and summary.topics[name].msgtype == 'std_msgs/msg/Float64MultiArray':
                    model_frames[name] = read_models(reader, name)
                    continue
                try:
                    series[name] = read_series(reader, name)
                except BagError as exc:
                    if topics is not None:
                        raise BagError(f'{bagdir}: {exc}') from None
                    skipped[name] = str(exc)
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
