"""Crash-safe segmented rosbag2 writing (no rclpy import).

:class:`SegmentedBagWriter` writes a standard rosbag2 *split* bag: one directory, several storage
files ``<bag>_<i>.mcap`` (or ``.db3``) and one ``metadata.yaml`` that lists every closed segment.
Each segment is written through public APIs — the ``mcap`` package's record classes for mcap
(``mcap.records``; Message and MessageIndex records packed to the spec's layout), Python's
``sqlite3`` (rosbag2's sqlite3 schema) for sqlite3, rosbags' typestore for the message definitions,
at the versions in :data:`REQUIRED` (checked when a writer starts: a missing or other version is a
:class:`BagError` naming the one needed) — into a staging
directory (``<bag>/.staging/<bag>_<i>/``); when the segment is closed its storage file is moved
into the bag directory and the bag's ``metadata.yaml`` is rewritten atomically (temporary file +
``os.replace``). A process killed at any moment therefore leaves a bag
that opens in ``rosbags.highlevel.AnyReader`` and holds every message of every closed segment; only
the open segment (at most one split period of data) is lost.
"""
from __future__ import annotations

import importlib
import itertools
import json
import math
import os
import re
import shutil
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mcap.records import Schema

__all__ = ['SUITE_KEY', 'STORAGES', 'REQUIRED', 'BagError', 'TopicSpec', 'SegmentedBagWriter',
           'suite_metadata', 'check_output_path', 'default_bag_name', 'require_writer']

#: key of this suite's entry in the rosbag2 ``custom_data`` mapping (value: a JSON object)
SUITE_KEY = 'anc_suite'
#: storage plugins supported for writing
STORAGES = ('mcap', 'sqlite3')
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


# Each segment's storage file is written through public APIs only: the ``mcap`` package's record
# classes (storage ``mcap``) or Python's ``sqlite3`` (storage ``sqlite3``); rosbags' typestore
# gives the message definitions and hashes. The versions are checked when a writer starts
# (:func:`require_writer`): the suite is tested with these ranges.
REQUIRED = {'mcap': ((1, 6), (2, 0)), 'rosbags': ((0, 11), (0, 12))}
#: packages each storage is written with
_STORAGE_PACKAGES = {'mcap': ('mcap', 'rosbags'), 'sqlite3': ('rosbags',)}
#: the public names used of each package (imported when a writer starts)
_PUBLIC_NAMES = {
    'mcap': (('mcap.records', ('Header', 'Schema', 'Channel', 'Chunk', 'ChunkIndex', 'DataEnd',
                               'Footer', 'Metadata', 'MetadataIndex', 'Statistics', 'SummaryOffset')),
             ('mcap.data_stream', ('RecordBuilder',)), ('mcap.opcode', ('Opcode',)),
             ('mcap.well_known', ('Profile', 'MessageEncoding')),
             ('mcap.writer', ('LIBRARY_IDENTIFIER',))),
    'rosbags': (('rosbags.typesys', ('Stores', 'get_typestore')),)}


def _installed_version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def require_writer(storage: str) -> None:
    """Raise :class:`BagError` naming the required versions when a package ``storage`` is
    written with is missing or outside the range this module is written against."""
    for dist in _STORAGE_PACKAGES[storage]:
        (lo_major, lo_minor), (hi_major, hi_minor) = REQUIRED[dist]
        want = f'{dist}>={lo_major}.{lo_minor},<{hi_major}.{hi_minor}'
        found = _installed_version(dist)
        parts = tuple(int(x) for x in re.findall(r'\d+', found or '')[:2])
        what = None
        if found is None or len(parts) < 2 or not (lo_major, lo_minor) <= parts < (hi_major, hi_minor):
            what = 'it is not installed' if found is None else f'found {dist} {found}'
        else:
            missing = []
            for module, names in _PUBLIC_NAMES[dist]:
                try:
                    missing += [n for n in names if not hasattr(importlib.import_module(module), n)]
                except ImportError as exc:
                    missing.append(f'{module} ({exc})')
            if missing:
                what = f'{dist} {found} is installed but lacks {", ".join(missing)}'
        if what:
            raise BagError(f'writing {storage} bags needs {want} ({what}); install the pinned '
                           f'versions: pip install -r requirements.txt')


def _qos_dicts(qos) -> list[dict]:
    """rosbag2 (version 9) form of rosbags ``Qos`` profiles: enum names in lower case."""
    def duration(t) -> dict:
        return {'sec': t.sec, 'nsec': t.nsec}

    return [{'history': q.history.name.lower(), 'depth': q.depth,
             'reliability': q.reliability.name.lower(), 'durability': q.durability.name.lower(),
             'deadline': duration(q.deadline), 'lifespan': duration(q.lifespan),
             'liveliness': q.liveliness.name.lower(),
             'liveliness_lease_duration': duration(q.liveliness_lease_duration),
             'avoid_ros_namespace_conventions': q.avoid_ros_namespace_conventions} for q in qos]


def _yaml_text(obj, sort_keys: bool = False) -> str:
    """Block-style YAML (libyaml's emitter when present: the pure-Python one costs ms)."""
    import yaml

    dumper = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
    return yaml.dump(obj, Dumper=dumper, default_flow_style=False, sort_keys=sort_keys)


def _metadata_text(info: dict) -> str:
    """A segment's own copy of its metadata (what rosbag2 embeds in each storage file), as JSON:
    valid YAML, and emitted in microseconds where YAML's representer takes milliseconds."""
    return json.dumps(info, sort_keys=False)


@dataclass(frozen=True)
class _Topic:
    """What every segment records of a topic, derived once: message definition, hash, QoS."""

    spec: TopicSpec
    msgdef: str
    encoding: str           # 'ros2msg' | 'ros2idl'
    rihs01: str
    qos_yaml: str

    @classmethod
    def derive(cls, spec: TopicSpec, typestore) -> _Topic:
        msgdef, _ = typestore.generate_msgdef(spec.msgtype, ros_version=2)
        encoding = 'ros2idl' if msgdef.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
        return cls(spec, msgdef, encoding, typestore.hash_rihs01(spec.msgtype),
                   _yaml_text(_qos_dicts(spec.qos)).strip())


#: the mcap file magic (spec: "Magic"), at the start and the end of every file
_MCAP_MAGIC = b'\x89MCAP0\r\n'
#: a chunk is closed after the message that takes it past this many bytes (the ``mcap`` package
#: Writer's default ``chunk_size`` and rule, so the files have the same chunks)
_CHUNK_SIZE = 1024 * 1024
#: Message record up to its data (spec: opcode 0x05, uint64 record length, uint16 channel_id,
#: uint32 sequence, uint64 log_time, uint64 publish_time); the record length is 22 + data
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')


def _record(rec) -> bytes:
    """One record of the ``mcap`` package's public record classes, serialized."""
    from mcap.data_stream import RecordBuilder

    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


def _message_index(channel: int, entries: list) -> bytes:
    """A MessageIndex record (spec: opcode 0x07, uint64 record length, uint16 channel_id, then
    Array<Tuple<Timestamp, uint64>>: uint32 byte length and the (log_time, offset) pairs), packed
    in one call: ``mcap.records.MessageIndex.write`` packs each entry on its own (≈ 1 µs)."""
    n = len(entries)
    return struct.pack(f'<BQHI{2 * n}Q', 0x07, 6 + 16 * n, channel, 16 * n,
                       *itertools.chain.from_iterable(entries))


class _McapSegment:
    """A segment file in mcap as the ``mcap`` package's Writer writes it (profile ``ros2``,
    uncompressed 1 MiB chunks, message and chunk indexes, statistics, summary with offsets, the
    segment's rosbag2 metadata in a ``rosbag2`` metadata record: the records rosbag2's own mcap
    storage writes), built from the package's public record classes (``mcap.records``); the
    Message and MessageIndex records, which the Writer builds one field at a time, are packed
    here with :mod:`struct` to the spec's layout. The bytes equal the Writer's for the same calls
    (``test_mcap_segment_bytes_equal_the_mcap_writers``)."""

    def __init__(self, staging: Path):
        from mcap.records import Header
        from mcap.well_known import Profile
        from mcap.writer import LIBRARY_IDENTIFIER

        staging.mkdir()
        self.file = staging / f'{staging.name}.mcap'
        self._fh = open(self.file, 'xb')
        self._pos = 0                           # bytes written to the file so far
        self._write(_MCAP_MAGIC + _record(Header(profile=Profile.ROS2,
                                                    library=f'anc_suite, {LIBRARY_IDENTIFIER}')))
        self._chunk = bytearray()               # the open chunk's records (uncompressed)
        self._index: dict[int, list] = {}       # channel → [(log_time, offset in the chunk)]
        self._schemas: dict[str, Schema] = {}
        self._channels: list = []               # mcap.records.Channel, id = position + 1
        self._chunk_indexes: list = []
        self._counts: dict[int, int] = {}       # channel → messages, in the order of the first
        self._metadata_indexes: list = []

    def _write(self, data) -> None:
        self._fh.write(data)
        self._pos += len(data)

    def add_topic(self, topic: _Topic) -> int:
        from mcap.records import Channel, Schema
        from mcap.well_known import MessageEncoding

        msgtype = topic.spec.msgtype
        schema = self._schemas.get(msgtype)
        if schema is None:              # as the Writer: schema and channel go into the chunk
            schema = self._schemas[msgtype] = Schema(
                id=len(self._schemas) + 1, name=msgtype, encoding=topic.encoding,
                data=topic.msgdef.encode())
            self._add_to_chunk(schema)
        channel = Channel(id=len(self._channels) + 1, topic=topic.spec.name,
                          message_encoding=MessageEncoding.CDR, schema_id=schema.id,
                          metadata={'offered_qos_profiles': topic.qos_yaml,
                                    'topic_type_hash': topic.rihs01})
        self._channels.append(channel)
        self._add_to_chunk(channel)
        return channel.id

    def _add_to_chunk(self, record) -> None:
        self._chunk += _record(record)
        if len(self._chunk) > _CHUNK_SIZE:
            self._finish_chunk()

    def write_batch(self, channel: int, items: list) -> None:
        pack, limit = _MESSAGE_HEAD.pack, _CHUNK_SIZE
        while items:
            chunk = self._chunk
            index = self._index.setdefault(channel, [])
            first, add = len(index), index.append
            for stamp, data in items:
                add((stamp, len(chunk)))
                chunk += pack(0x05, 22 + len(data), channel, 0, stamp, stamp)
                chunk += data
                if len(chunk) > limit:     # as the Writer: closed after the message past the size
                    break
            else:
                return
            self._finish_chunk()
            items = items[len(index) - first:]

    def _finish_chunk(self) -> None:
        """Write the open chunk (if it holds a message) and its message indexes."""
        from mcap.records import Chunk, ChunkIndex

        index, data = self._index, self._chunk
        if not index:
            return
        self._index, self._chunk = {}, bytearray()
        start = min(min(entries)[0] for entries in index.values())
        end = max(max(entries)[0] for entries in index.values())
        record = _record(Chunk(compression='', data=bytes(data), message_start_time=start,
                               message_end_time=end, uncompressed_crc=zlib.crc32(data),
                               uncompressed_size=len(data)))
        chunk_start = self._pos
        self._write(record)
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        for channel, entries in index.items():
            offsets[channel] = self._pos + sum(len(b) for b in parts)
            parts.append(_message_index(channel, entries))
            self._counts[channel] = self._counts.get(channel, 0) + len(entries)
        indexes = b''.join(parts)
        self._write(indexes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=len(record), message_index_offsets=offsets,
            message_index_length=len(indexes), compression='', compressed_size=len(data),
            uncompressed_size=len(data)))

    def close(self, info: dict) -> None:
        from mcap.records import DataEnd, Metadata, MetadataIndex

        # as the Writer: the metadata record is written before the open chunk is finished
        record = _record(Metadata(name='rosbag2',
                                   metadata={'serialized_metadata': _metadata_text(info)}))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record),
                                                    name='rosbag2'))
        self._write(record)
        self._finish_chunk()
        self._write(_record(DataEnd(data_section_crc=0)))    # not computed (0), as the Writer
        self._write_summary()
        self._fh.close()

    def _statistics(self):
        from mcap.records import Statistics

        chunks = self._chunk_indexes
        return Statistics(
            attachment_count=0, channel_count=len(self._channels),
            channel_message_counts=dict(self._counts), chunk_count=len(chunks),
            message_count=sum(self._counts.values()),
            message_end_time=max((c.message_end_time for c in chunks), default=0),
            message_start_time=min((c.message_start_time for c in chunks), default=0),
            metadata_count=len(self._metadata_indexes), schema_count=len(self._schemas))

    def _write_summary(self) -> None:
        """Summary section (schemas, channels, statistics, chunk indexes, attachment indexes
        (none), metadata indexes), one summary offset per group, footer (with the summary CRC)
        and the closing magic: in the Writer's order."""
        from mcap.opcode import Opcode
        from mcap.records import Footer, SummaryOffset

        start = self._pos
        groups = [(Opcode.SCHEMA, list(self._schemas.values())), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [self._statistics()]),
                  (Opcode.CHUNK_INDEX, self._chunk_indexes), (Opcode.ATTACHMENT_INDEX, []),
                  (Opcode.METADATA_INDEX, self._metadata_indexes)]
        parts, offsets = [], []
        size = 0
        for opcode, records in groups:
            group = b''.join(_record(r) for r in records)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + size,
                                         group_length=len(group)))
            parts.append(group)
            size += len(group)
        offset_start = start + size
        parts += [_record(o) for o in offsets]
        summary = b''.join(parts)
        footer = _record(Footer(summary_start=start, summary_offset_start=offset_start,
                                     summary_crc=0))[:-4]        # without summary_crc
        crc = zlib.crc32(footer, zlib.crc32(summary))
        self._write(summary + footer + struct.pack('<I', crc) + _MCAP_MAGIC)

    def abort(self) -> None:
        self._fh.close()


#: rosbag2's sqlite3 storage schema, version 4, as rosbags 0.11 writes it
_SQLITE_SCHEMA = """
CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL,
                      metadata TEXT NOT NULL);
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                    serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
                    type_description_hash TEXT NOT NULL);
CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
                                 encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL,
                                 type_description_hash TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                      timestamp INTEGER NOT NULL, data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
INSERT INTO schema(schema_version, ros_distro) VALUES (4, 'rosbags');
"""


class _Sqlite3Segment:
    """A segment file in rosbag2's sqlite3 storage schema, written with Python's ``sqlite3``
    (rosbags' public ``Writer`` emits YAML with ruamel's pure-Python emitter for every topic of
    every segment: several times the cost of a segment here; ``test_bag.py`` compares the rows
    with what that Writer stores)."""

    def __init__(self, staging: Path):
        import sqlite3

        staging.mkdir()
        self.file = staging / f'{staging.name}.db3'
        self._db = sqlite3.connect(self.file)
        self._db.executescript(_SQLITE_SCHEMA)
        self._types: set[str] = set()
        self._topics = 0

    def add_topic(self, topic: _Topic) -> int:
        msgtype = topic.spec.msgtype
        if msgtype not in self._types:
            self._types.add(msgtype)
            self._db.execute('INSERT INTO message_definitions (topic_type, encoding, '
                             'encoded_message_definition, type_description_hash) VALUES(?, ?, ?, ?)',
                             (msgtype, topic.encoding, topic.msgdef, topic.rihs01))
        self._topics += 1
        self._db.execute('INSERT INTO topics VALUES(?, ?, ?, ?, ?, ?)',
                         (self._topics, topic.spec.name, msgtype, 'cdr', topic.qos_yaml,
                          topic.rihs01))
        return self._topics

    def write_batch(self, channel: int, items: list) -> None:
        self._db.executemany('INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                             [(channel, stamp, data) for stamp, data in items])

    def close(self, info: dict) -> None:
        self._db.execute('INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)',
                         (_BAG_VERSION, _metadata_text(info)))
        self._db.commit()
        self._db.close()

    def abort(self) -> None:
        self._db.close()


_SEGMENT_WRITERS = {'mcap': _McapSegment, 'sqlite3': _Sqlite3Segment}


@dataclass
class _Segment:
    path: str
    start: int
    end: int
    count: int
    counts: dict


def _bag_info(segments: list, topics: dict, storage: str, created_ns: int, custom: dict) -> dict:
    """The ``rosbag2_bagfile_information`` mapping of ``segments`` (closed, or the one closing)
    with the topics in ``topics`` (name → :class:`_Topic`)."""
    count = sum(s.count for s in segments)
    nonempty = [s for s in segments if s.count]
    start = min((s.start for s in nonempty), default=created_ns)
    end = max((s.end for s in nonempty), default=start)
    return {
        'version': _BAG_VERSION,
        'storage_identifier': storage,
        'relative_file_paths': [s.path for s in segments],
        'duration': {'nanoseconds': max(0, end - start)},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': name,
                'type': t.spec.msgtype,
                'serialization_format': 'cdr',
                'offered_qos_profiles': _qos_dicts(t.spec.qos),
                'type_description_hash': t.rihs01,
            },
            'message_count': sum(s.counts.get(name, 0) for s in segments),
        } for name, t in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'files': [{
            'path': s.path,
            'starting_time': {'nanoseconds_since_epoch': s.start if s.count else start},
            'duration': {'nanoseconds': max(0, s.end - s.start) if s.count else 0},
            'message_count': s.count,
        } for s in segments],
        'custom_data': dict(custom) or None,
        'ros_distro': 'rosbags',
    }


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

    Raises
    ------
    BagError
        A package the storage is written with is missing or of a version outside
        :data:`REQUIRED` (the message names the versions needed).

    Notes
    -----
    Not thread-safe: one thread owns the writer. Call :meth:`write` for each message,
    :meth:`split` to close the open segment (the recorder does so every ``split_every_s``) and
    :meth:`close` at the end. A topic's connection (type, offered QoS) is fixed by the first
    :meth:`add_topic`.
    """

    def __init__(self, path, *, storage: str = 'mcap', custom_data: dict | None = None,
                 overwrite: bool = False, fsync: bool = True, typestore=None):
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        require_writer(storage)
        self.path = check_output_path(path, overwrite)
        self.storage = storage
        self.custom_data = {}
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ValueError('custom_data must map strings to strings')
            self.custom_data[key] = value
        self.fsync = bool(fsync)
        if typestore is None:
            from rosbags.typesys import Stores, get_typestore

            typestore = get_typestore(Stores.ROS2_KILTED)
        self.typestore = typestore
        self.topics: dict[str, TopicSpec] = {}
        self.segments: list[_Segment] = []
        self._derived: dict[str, _Topic] = {}
        self._segment: Any = None            # the open segment's writer (mcap or sqlite3)
        self._channels: dict[str, int] = {}
        self._seg_counts: dict[str, int] = {}
        self._seg_start = 2**63 - 1
        self._seg_end = 0
        self._seg_opened = 0.0
        self._created_ns = time.time_ns()
        self._closed = False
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
        self._derived[spec.name] = _Topic.derive(spec, self.typestore)
        self.topics[spec.name] = spec
        if self._segment is not None:
            self._add_channel(spec.name)

    def _add_channel(self, name: str) -> None:
        self._channels[name] = self._segment.add_topic(self._derived[name])
        self._seg_counts[name] = 0

    def _open_segment(self) -> None:
        name = f'{self.path.name}_{len(self.segments)}'
        staging = self.path / _STAGING / name
        if staging.exists():
            shutil.rmtree(staging)
        self._segment = _SEGMENT_WRITERS[self.storage](staging)
        self._channels = {}
        self._seg_counts = {}
        self._seg_start, self._seg_end = 2**63 - 1, 0
        self._seg_opened = time.monotonic()
        for topic in self.topics:
            self._add_channel(topic)

    @property
    def segment_age_s(self) -> float:
        """Seconds since the open segment was opened (0 when none is open)."""
        return time.monotonic() - self._seg_opened if self._segment is not None else 0.0

    def _channel(self, topic: str) -> int:
        """The open segment's channel of ``topic`` (opening a segment if none is open)."""
        if self._closed:
            raise BagError(f'{self.path}: bag is closed')
        if self._segment is None:
            self._open_segment()
        channel = self._channels.get(topic)
        if channel is None:
            raise ValueError(f'topic {topic!r} was not added to the bag')
        return channel

    def write(self, topic: str, timestamp_ns: int, data) -> None:
        """Append one serialized (CDR) message of a registered topic to the open segment."""
        self.write_batch(topic, [(timestamp_ns, data)])

    def write_batch(self, topic: str, items) -> None:
        """Append ``(timestamp_ns, data)`` pairs of one topic."""
        channel = self._channel(topic)
        items = items if isinstance(items, list) else list(items)
        if not items:
            return
        self._segment.write_batch(channel, items)
        stamps = [stamp for stamp, _ in items]
        self._seg_start = min(self._seg_start, min(stamps))
        self._seg_end = max(self._seg_end, max(stamps))
        self._seg_counts[topic] += len(items)

    @property
    def message_count(self) -> int:
        """Messages in closed segments plus the open one."""
        return sum(s.count for s in self.segments) + sum(self._seg_counts.values())

    # -- segments ----------------------------------------------------------------------------
    def split(self) -> bool:
        """Close the open segment (if it holds messages), move it into the bag and rewrite the
        metadata. Returns True if a segment was closed."""
        if self._segment is None:
            return False
        count = sum(self._seg_counts.values())
        if count == 0:
            return False
        self._finish_segment(_Segment('', self._seg_start, self._seg_end, count,
                                      dict(self._seg_counts)))
        self._write_metadata()
        return True

    def _finish_segment(self, seg: _Segment) -> None:
        """Close the open segment as ``seg`` and move its storage file into the bag."""
        segment, self._segment = self._segment, None
        src = segment.file
        seg.path = src.name
        segment.close(_bag_info([seg], self._derived, self.storage, self._created_ns,
                                self.custom_data))
        if self.fsync:
            with open(src, 'rb') as fh:
                os.fsync(fh.fileno())
        os.replace(src, self.path / src.name)
        shutil.rmtree(src.parent, ignore_errors=True)
        self.segments.append(seg)
        self._seg_counts = {}

    def close(self) -> None:
        """Close the open segment and write the final metadata (idempotent)."""
        if self._closed:
            return
        self.split()
        if self._segment is not None:       # an open segment with no messages
            self._segment.abort()
            self._segment = None
        self._closed = True
        if not self.segments:
            # an empty bag still gets one (empty) storage file so every rosbag2 tool opens it
            self._open_segment()
            self._finish_segment(_Segment('', self._created_ns, self._created_ns, 0, {}))
        shutil.rmtree(self.path / _STAGING, ignore_errors=True)
        self._write_metadata()

    def abort(self) -> None:
        """Drop the open segment without writing it (the closed ones stay readable)."""
        if self._segment is not None:
            try:
                self._segment.abort()
            finally:
                self._segment = None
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
        return _bag_info(self.segments, self._derived, self.storage, self._created_ns,
                         self.custom_data)

    def _write_metadata(self) -> None:
        text = _yaml_text({'rosbag2_bagfile_information': self.metadata()}, sort_keys=True)
        _atomic_write(self.path / 'metadata.yaml', text, self.fsync)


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
    info: dict[str, Any] = {'format': 1}
    if dt is not None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be a finite number > 0 s, got {dt!r}')
        info['dt'] = float(dt)
    if plant:
        info['plant'] = str(plant)
    info.update({k: v for k, v in extra.items() if v not in (None, '')})
    return {SUITE_KEY: json.dumps(info, sort_keys=True)}
