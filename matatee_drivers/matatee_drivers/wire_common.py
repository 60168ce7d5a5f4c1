"""Framing shared by the MA-TEE serial protocols (docs/protocol.md, "Frame"): sync, header,
CRC, an incremental resynchronizing decoder, and the device-to-host clock mapping.

ROS-free, pure Python + numpy: the emulator, the nodes, the tests and the bench all use it.

Frame, all multi-byte fields little-endian:

    offset  size  field
    0       2     sync 0xA5 0x5A
    2       2     length   uint16, payload bytes only
    4       1     type     uint8 (TYPE_ARRAY, TYPE_IMU)
    5       4     sequence uint32, +1 per frame of that type, wraps at 2^32
    9       L     payload
    9+L     2     crc      uint16, CRC-16/CCITT-FALSE over bytes 2 .. 9+L-1 (all but sync and crc)
"""

from __future__ import annotations

import binascii
import collections
import dataclasses
import struct
from typing import Mapping, NamedTuple

SYNC = b'\xa5\x5a'
HEADER = struct.Struct('<2sHBI')  # sync, length, type, sequence
HEADER_SIZE = HEADER.size  # 9
CRC_SIZE = 2
OVERHEAD = HEADER_SIZE + CRC_SIZE  # 11 bytes around every payload
MAX_PAYLOAD = 1024  # no frame type is longer; bounds the decoder's buffer

TYPE_ARRAY = 0x01
TYPE_IMU = 0x02

# CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; check("123456789") = 0x29B1
# (Greg Cook's CRC catalogue). binascii.crc_hqx is exactly this polynomial, unreflected, with a
# caller-given init, in C.
CRC_INIT = 0xFFFF
CRC_CHECK = 0x29B1

_U16 = struct.Struct('<H')


def crc16(data, init: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE of `data` (bytes-like)."""
    return binascii.crc_hqx(data, init)


def encode_frame(frame_type: int, sequence: int, payload: bytes) -> bytes:
    """One complete frame around `payload` (sequence taken modulo 2^32)."""
    if not 0 <= frame_type <= 0xFF:
        raise ValueError(f'frame_type must be 0..255, got {frame_type!r}')
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f'payload has {len(payload)} bytes, more than MAX_PAYLOAD = {MAX_PAYLOAD}')
    head = HEADER.pack(SYNC, len(payload), frame_type, int(sequence) & 0xFFFFFFFF)
    body = head[2:] + payload
    return SYNC + body + _U16.pack(crc16(body))


class Frame(NamedTuple):
    type: int
    sequence: int
    payload: bytes


@dataclasses.dataclass
class DecoderStats:
    """Cumulative counters of one decoder (reported on /diagnostics as they are)."""

    bytes_in: int = 0  # every byte fed
    frames_ok: int = 0  # frames that passed header and CRC checks (the only ones emitted)
    crc_errors: int = 0  # complete frames whose CRC did not match (corrupted in transit)
    truncated: int = 0  # frames cut short: the next frame's header starts inside, or the
    # stream ended (reset) part-way through one
    bad_headers: int = 0  # sync found but type/length not a known pair (false sync or corrupt)
    garbage_bytes: int = 0  # bytes discarded: not part of any good frame
    resyncs: int = 0  # times the decoder lost lock and skipped bytes to find a frame
    sequence_gaps: int = 0  # times sequence jumped forward by more than 1
    frames_lost: int = 0  # frames missing in those gaps
    sequence_resets: int = 0  # times sequence went backwards or repeated (device reboot)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class FrameDecoder:
    """Incremental decoder: feed() any chunking of a byte stream, get the good frames back.

    Resynchronization: scan for SYNC; a header is accepted only if (type, length) is one of
    `frame_types`; wait for the whole frame; emit it only if its CRC matches. On any failure
    skip one byte past the sync and scan again, so a frame starting inside a corrupted one is
    still found. The output and the counters do not depend on how the stream is chunked.
    """

    def __init__(self, frame_types: Mapping[int, int]):
        if not frame_types:
            raise ValueError('frame_types must name at least one (type: payload length)')
        for t, n in frame_types.items():
            if not 0 <= int(t) <= 0xFF or not 0 <= int(n) <= MAX_PAYLOAD:
                raise ValueError(
                    f'frame_types entry {t!r}: {n!r} is not a type 0..255 with length '
                    f'0..{MAX_PAYLOAD}'
                )
        self._types = {int(t): int(n) for t, n in frame_types.items()}
        self._buf = bytearray()
        self._skipping = False
        self._last_seq: dict[int, int] = {}
        self.stats = DecoderStats()

    def _header_ok(self, pos: int) -> bool:
        _, length, ftype, _ = HEADER.unpack_from(self._buf, pos)
        return self._types.get(ftype) == length

    def _discard(self, n: int):
        if n <= 0:
            return
        self.stats.garbage_bytes += n
        if not self._skipping:
            self._skipping = True
            self.stats.resyncs += 1

    def _sequence(self, ftype: int, seq: int):
        last = self._last_seq.get(ftype)
        self._last_seq[ftype] = seq
        if last is None:
            return
        missing = (seq - last - 1) & 0xFFFFFFFF
        if missing == 0:
            return
        if missing < 0x80000000:
            self.stats.sequence_gaps += 1
            self.stats.frames_lost += missing
        else:
            self.stats.sequence_resets += 1

    def _starts_inside(self, start: int, end: int) -> bool:
        """True if a valid header begins at buf[start:end] (the frame there was cut short)."""
        buf = self._buf
        i = buf.find(SYNC, start, end + 1)
        while i >= 0:
            if i + HEADER_SIZE <= len(buf) and self._header_ok(i):
                return True
            i = buf.find(SYNC, i + 1, end + 1)
        return False

    def feed(self, data) -> list:
        """Append bytes; return the frames completed by them, in stream order."""
        buf = self._buf
        buf += data
        self.stats.bytes_in += len(data)
        out = []
        pos = 0
        n = len(buf)
        types = self._types
        stats = self.stats
        while True:
            i = buf.find(SYNC, pos)
            if i < 0:
                # A sync may straddle this chunk and the next: keep a trailing first sync byte.
                keep = 1 if n > pos and buf[n - 1] == SYNC[0] else 0
                self._discard(n - keep - pos)
                pos = n - keep
                break
            self._discard(i - pos)
            pos = i
            if n - pos < HEADER_SIZE:
                break
            _, length, ftype, seq = HEADER.unpack_from(buf, pos)
            if types.get(ftype) != length:
                stats.bad_headers += 1
                self._discard(1)
                pos += 1
                continue
            end = pos + HEADER_SIZE + length + CRC_SIZE
            if n < end:
                break
            if (
                crc16(memoryview(buf)[pos + 2 : end - CRC_SIZE])
                != _U16.unpack_from(buf, end - CRC_SIZE)[0]
            ):
                # Truncated or corrupted? A header starting inside (up to the last byte) says
                # truncated; wait until such a header would be complete, so the verdict does
                # not depend on where the chunks end.
                if n < end + HEADER_SIZE - 1:
                    break
                if self._starts_inside(pos + 1, end):
                    stats.truncated += 1
                else:
                    stats.crc_errors += 1
                self._discard(1)
                pos += 1
                continue
            out.append(Frame(ftype, seq, bytes(buf[pos + HEADER_SIZE : end - CRC_SIZE])))
            stats.frames_ok += 1
            self._skipping = False
            self._sequence(ftype, seq)
            pos = end
        del buf[:pos]
        return out

    def pending(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self):
        """The stream ended (port closed): drop what is held, counting a partial frame as
        truncated (a complete one held for its verdict as a CRC error). Sequence tracking
        continues (a reconnect to the same device shows its gap)."""
        buf = self._buf
        if len(buf) >= HEADER_SIZE and buf[:2] == SYNC and self._header_ok(0):
            end = HEADER_SIZE + HEADER.unpack_from(buf, 0)[1] + CRC_SIZE
            # Complete frames are held only when their CRC failed (waiting for the verdict).
            if len(buf) >= end and not self._starts_inside(1, end):
                self.stats.crc_errors += 1
            else:
                self.stats.truncated += 1
        self._discard(len(buf))
        buf.clear()
        self._skipping = False


class DeviceClock:
    """Maps a device's uint32 microsecond clock to host time.

    The host-minus-device offset of each frame is the true offset plus the (positive)
    transport delay; the minimum over a sliding window is the least-delayed frame's, the
    usual estimator for one-way clock mapping (e.g. Moon, Skelly & Towsley, "Estimation and
    removal of clock skew from network delay measurements", INFOCOM 1999). A window of a few
    seconds follows the crystal drift (tens of ppm) while riding over delay bursts.
    Device time is unwrapped across the 2^32 us wrap (71.6 min); a jump that disagrees with
    host time by more than `reset_tolerance` (a device reboot) restarts the mapping.
    """

    def __init__(self, window: float = 5.0, reset_tolerance: float = 1.0):
        if not window > 0.0:
            raise ValueError(f'window must be > 0 s, got {window!r}')
        if not reset_tolerance > 0.0:
            raise ValueError(f'reset_tolerance must be > 0 s, got {reset_tolerance!r}')
        self.window = float(window)
        self.reset_tolerance = float(reset_tolerance)
        self.resets = 0
        self._restart()

    def _restart(self):
        self._last_raw = None
        self._last_host = None
        self._unwrapped = 0
        self._mins = collections.deque()  # (device s, offset s), offsets increasing

    def update(self, device_us: int, host_time: float) -> float:
        """Host-time stamp of the sample taken at device time `device_us` and received at
        `host_time` (s)."""
        raw = int(device_us) & 0xFFFFFFFF
        if self._last_raw is not None:
            step = ((raw - self._last_raw) & 0xFFFFFFFF) * 1e-6
            if abs(step - (host_time - self._last_host)) > self.reset_tolerance:
                self.resets += 1
                self._restart()
        if self._last_raw is None:
            self._unwrapped = raw
        else:
            self._unwrapped += (raw - self._last_raw) & 0xFFFFFFFF
        self._last_raw, self._last_host = raw, host_time
        dev = self._unwrapped * 1e-6
        offset = host_time - dev
        mins = self._mins
        while mins and mins[-1][1] >= offset:
            mins.pop()
        mins.append((dev, offset))
        while mins[0][0] < dev - self.window:
            mins.popleft()
        return dev + mins[0][1]
