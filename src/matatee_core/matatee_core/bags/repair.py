"""Repair a rosbag2 MCAP bag whose writer did not close it (SIGKILL, power loss, full disk):
read the MCAP record by record up to the last complete, intact chunk, and write what it held
as a new, valid bag (rosbags Writer: MCAP with summary and index, metadata.yaml version 9).

MCAP framing (https://mcap.dev/spec): magic, then records of opcode (u8), length (u64),
content. The recorder writes Schema and Channel records inside chunks, so every topic whose
first chunk survived is recovered with its schema text and offered QoS profiles.

A bag that already opens and whose metadata agrees with its storage is left alone.
"""

from __future__ import annotations

import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from matatee_core.bags import types as bag_types
from matatee_core.bags.read import BagError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
)
OP_DATA_END = 0x0F

_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_MSG_HEAD = struct.Struct('<HIQQ')
_CHUNK_HEAD = struct.Struct('<QQQI')


class _Corrupt(Exception):
    pass


@dataclass
class Recovered:
    """What a scan of one MCAP file found."""

    schemas: dict = field(default_factory=dict)  # id -> (name, encoding, text)
    channels: dict = field(default_factory=dict)  # id -> (schema_id, topic, encoding, metadata)
    messages: list = field(default_factory=list)  # (channel_id, log_time ns, data)
    chunks: int = 0
    valid_bytes: int = 0  # file offset after the last record used
    file_bytes: int = 0
    complete: bool = False  # reached DataEnd / Footer
    stop_reason: str = ''


@dataclass
class RepairReport:
    path: Path
    action: str  # 'none' (healthy) | 'recovered'
    output: Path
    messages: int = 0
    chunks: int = 0
    topics: dict = field(default_factory=dict)  # topic -> messages
    dropped_bytes: int = 0
    backup: Path | None = None
    note: str = ''


def _string(buf, pos):
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise _Corrupt('string runs past its record')
    return bytes(buf[pos : pos + n]).decode('utf-8'), pos + n


def _records(buf, pos, end):
    """(opcode, content memoryview, next pos) for each complete record in buf[pos:end]."""
    while pos < end:
        if pos + 9 > end:
            raise _Corrupt(f'record header cut off at byte {pos}')
        op = buf[pos]
        (length,) = _U64.unpack_from(buf, pos + 1)
        start = pos + 9
        if start + length > end:
            raise _Corrupt(f'record (opcode 0x{op:02x}, {length} bytes) cut off at byte {pos}')
        yield op, buf[start : start + length], start + length
        pos = start + length


def _parse_schema(rec):
    (sid,) = _U16.unpack_from(rec, 0)
    name, p = _string(rec, 2)
    encoding, p = _string(rec, p)
    (n,) = _U32.unpack_from(rec, p)
    data = bytes(rec[p + 4 : p + 4 + n])
    if len(data) != n:
        raise _Corrupt(f'schema {name} data cut off')
    return sid, (name, encoding, data.decode('utf-8'))


def _parse_channel(rec):
    cid, sid = struct.unpack_from('<HH', rec, 0)
    topic, p = _string(rec, 4)
    encoding, p = _string(rec, p)
    (n,) = _U32.unpack_from(rec, p)
    p += 4
    end = p + n
    meta = {}
    while p < end:
        k, p = _string(rec, p)
        v, p = _string(rec, p)
        meta[k] = v
    return cid, (sid, topic, encoding, meta)


def _decompress(data, compression, size):
    if compression == '':
        return data
    if compression == 'zstd':
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        return zstd.decompress(bytes(data))
    if compression == 'lz4':
        import lz4.frame

        return lz4.frame.decompress(bytes(data))
    raise _Corrupt(f'unsupported chunk compression {compression!r}')


def _take(found, op, rec):
    if op == OP_SCHEMA:
        sid, schema = _parse_schema(rec)
        found.schemas[sid] = schema
    elif op == OP_CHANNEL:
        cid, channel = _parse_channel(rec)
        found.channels[cid] = channel
    elif op == OP_MESSAGE:
        cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(rec, 0)
        found.messages.append((cid, log_time, bytes(rec[_MSG_HEAD.size :])))


def scan_mcap(path: str | os.PathLike[str]) -> Recovered:
    """Everything readable in an MCAP file, in file order, up to the first damage."""
    import zlib

    data = memoryview(Path(path).read_bytes())
    found = Recovered(file_bytes=len(data))
    if bytes(data[:8]) != MAGIC:
        raise BagError(f'{path}: not an MCAP file (bad magic)')
    pos = 8
    try:
        for op, rec, nxt in _records(data, pos, len(data)):
            if op in (OP_DATA_END, OP_FOOTER):
                found.complete = True
                found.valid_bytes = nxt
                break
            if op == OP_CHUNK:
                try:
                    _start, _end, size, crc = _CHUNK_HEAD.unpack_from(rec, 0)
                    compression, p = _string(rec, _CHUNK_HEAD.size)
                    (n,) = _U64.unpack_from(rec, p)
                    body = rec[p + 8 : p + 8 + n]
                    if len(body) != n:
                        raise _Corrupt('chunk data cut off')
                    raw = _decompress(body, compression, size)
                    if len(raw) != size:
                        raise _Corrupt(f'chunk holds {len(raw)} bytes, its header says {size}')
                    if crc and zlib.crc32(raw) != crc:
                        raise _Corrupt('chunk CRC mismatch')
                    raw = memoryview(raw)
                    # Parse into a scratch copy: a chunk is taken whole or not at all.
                    part = Recovered()
                    part.schemas, part.channels = dict(found.schemas), dict(found.channels)
                    for iop, irec, _ in _records(raw, 0, len(raw)):
                        _take(part, iop, irec)
                except (_Corrupt, struct.error, UnicodeDecodeError, ValueError, OSError) as exc:
                    found.stop_reason = f'damaged chunk at byte {nxt - len(rec) - 9}: {exc}'
                    break
                found.schemas, found.channels = part.schemas, part.channels
                found.messages.extend(part.messages)
                found.chunks += 1
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                try:
                    _take(found, op, rec)
                except (_Corrupt, struct.error, UnicodeDecodeError) as exc:
                    found.stop_reason = f'damaged record at byte {nxt - len(rec) - 9}: {exc}'
                    break
            found.valid_bytes = nxt
    except _Corrupt as exc:
        found.stop_reason = str(exc)
    if not found.stop_reason and not found.complete:
        found.stop_reason = 'file ends without a summary (writer did not close it)'
    return found


def _bag_files(path: Path):
    if path.is_file():
        return path.parent, [path]
    mcaps = sorted(path.glob('*.mcap'))
    if not mcaps:
        raise BagError(f'{path}: no .mcap file to repair (only MCAP bags can be repaired)')
    return path, mcaps


def _healthy(path: Path) -> bool:
    from matatee_core.bags.read import bag_info

    try:
        info = bag_info(path)
    except BagError:
        return False
    from rosbags.rosbag2.storage_mcap import McapReader

    try:
        for mcap in path.glob('*.mcap'):
            r = McapReader(mcap)
            r.open()
            n = r.metadata.message_count
            r.close()
            if n != info.message_count:
                return False
    except Exception:
        return False
    return True


def _hash(msgtype, text, store):
    if bag_types.has_type(store, msgtype):
        return bag_types.type_hash(msgtype, store)
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    fresh = get_typestore(Stores.ROS2_JAZZY)
    try:
        fresh.register(get_types_from_msg(text, msgtype))
        return fresh.hash_rihs01(msgtype)
    except Exception:
        return 'RIHS01_' + '0' * 64  # unknown type: rosbag2 accepts an empty-looking hash


def write_recovered(found: Recovered, out: Path, store: Typestore | None = None) -> dict[str, int]:
    """A new bag at `out` (must not exist) holding what scan_mcap recovered."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos

    store = store if store is not None else bag_types.typestore()
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data('repaired', 'matatee bag repair')
    writer.open()
    conns = {}
    counts = {}
    try:
        for cid, (sid, topic, encoding, meta) in sorted(found.channels.items()):
            if sid not in found.schemas:
                continue
            name, _enc, text = found.schemas[sid]
            try:
                msgtype = bag_types.normalize_type(name)
                qos = parse_qos(meta.get('offered_qos_profiles', ''))
            except Exception:
                continue
            conns[cid] = writer.add_connection(
                topic,
                msgtype,
                msgdef=text,
                rihs01=_hash(msgtype, text, store),
                serialization_format=encoding or 'cdr',
                offered_qos_profiles=qos,
            )
            counts[topic] = 0
        for cid, t, data in sorted(found.messages, key=lambda m: m[1]):
            conn = conns.get(cid)
            if conn is not None:
                writer.write(conn, t, data)
                counts[conn.topic] += 1
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return counts


def repair_bag(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    store: Typestore | None = None,
) -> RepairReport:
    """Repair the bag at `path` in place (the damaged MCAP kept as <name>.damaged) or into a
    new bag folder `out`. A healthy bag is left alone (action 'none')."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if out is None and path.is_dir() and _healthy(path):
        return RepairReport(path, 'none', path, note='bag is healthy: nothing to repair')
    bag_dir, mcaps = _bag_files(path)
    if len(mcaps) != 1:
        raise BagError(f'{bag_dir}: {len(mcaps)} .mcap files; repair handles one-file bags')
    mcap = mcaps[0]
    found = scan_mcap(mcap)
    if not found.channels:
        raise BagError(f'{mcap}: nothing recoverable ({found.stop_reason or "no channels"})')
    if out is not None:
        out = Path(out)
        if out.exists():
            raise BagError(f'{out}: exists already, not overwriting')
        counts = write_recovered(found, out, store)
        backup = None
    else:
        tmp_root = bag_dir.parent / f'.{bag_dir.name}.repair'
        if tmp_root.exists():
            shutil.rmtree(tmp_root)
        tmp = tmp_root / bag_dir.name
        tmp_root.mkdir()
        try:
            counts = write_recovered(found, tmp, store)
            backup = mcap.with_name(mcap.name + '.damaged')
            mcap.rename(backup)
            for f in tmp.iterdir():
                shutil.move(str(f), str(bag_dir / f.name))
        finally:
            shutil.rmtree(tmp_root, ignore_errors=True)
        out = bag_dir
    return RepairReport(
        path,
        'recovered',
        out,
        messages=sum(counts.values()),
        chunks=found.chunks,
        topics=counts,
        dropped_bytes=found.file_bytes - found.valid_bytes,
        backup=backup,
        note=found.stop_reason if not found.complete else 'storage was complete',
    )
