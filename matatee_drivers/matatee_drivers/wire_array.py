"""The magnetometer-array frame (docs/protocol.md, "Array frame"): encode, decode, and the
host-side conversion raw LSB (board order) -> calibrated tesla in {W} (geometry order) with
per-sensor status.

ROS-free, numpy only. Payload of frame type TYPE_ARRAY, little-endian:

    offset   size     field
    0        4        device_time  uint32, us, when the sample set was latched
    4        B        board_status uint8 per board, BOARD_* bit flags
    4+B      6*B*S    samples      int16 [board][slot][x, y, z], raw IIS2MDC output

B = 9 boards, S = 4 sensors per board for the MA-TEE array: 229 bytes, 240 with the framing.
"""

from __future__ import annotations

import dataclasses
import re
import struct

import numpy as np

from matatee_core import config as core_config

from . import wire_common
from .wire_common import TYPE_ARRAY, FrameDecoder, encode_frame

N_BOARDS = 9
SLOTS = 4

BOARD_DATA_READY = 0x01  # every sensor of the board gave a new sample since the last frame
BOARD_I2C_ERROR = 0x02  # a read on the board failed this cycle: its samples are not valid
BOARD_OVERFLOW = (
    0x04  # a sensor overran (IIS2MDC STATUS_REG Zyxor): a sample was lost, this one is good
)
BOARD_RESERVED = 0xF8  # sent as 0

RAW_MIN = -32768
RAW_MAX = 32767

# Sensor status values of matatee_msgs/SensorArrayField (kept here so this module stays ROS-free;
# the test of the node checks they agree with the message constants).
STATUS_OK = 0
STATUS_SATURATED = 1
STATUS_INVALID = 2
STATUS_STALE = 3

_TIME = struct.Struct('<I')
_ID = re.compile(r'^b(\d+)s(\d+)$')


def payload_length(n_boards: int = N_BOARDS, slots: int = SLOTS) -> int:
    return 4 + n_boards + 6 * n_boards * slots


def frame_length(n_boards: int = N_BOARDS, slots: int = SLOTS) -> int:
    return payload_length(n_boards, slots) + wire_common.OVERHEAD


def make_decoder(n_boards: int = N_BOARDS, slots: int = SLOTS) -> FrameDecoder:
    return FrameDecoder({TYPE_ARRAY: payload_length(n_boards, slots)})


@dataclasses.dataclass(frozen=True)
class ArrayFrame:
    sequence: int
    device_time: int  # us, uint32
    board_status: np.ndarray  # (B,) uint8, BOARD_* flags
    raw: np.ndarray  # (B, S, 3) int16, board order


def encode_array(sequence: int, device_time: int, raw, board_status) -> bytes:
    """A complete array frame. raw: (B, S, 3) integers in int16 range; board_status: (B,)."""
    raw = np.asarray(raw)
    status = np.asarray(board_status)
    if raw.ndim != 3 or raw.shape[2] != 3:
        raise ValueError(f'raw must have shape (boards, slots, 3), got {raw.shape}')
    if status.shape != (raw.shape[0],):
        raise ValueError(f'board_status must have shape ({raw.shape[0]},), got {status.shape}')
    if not np.issubdtype(raw.dtype, np.integer) or raw.min() < RAW_MIN or raw.max() > RAW_MAX:
        raise ValueError(
            f'raw must be integers in [{RAW_MIN}, {RAW_MAX}], got dtype {raw.dtype}, '
            f'range [{raw.min()}, {raw.max()}]'
        )
    if not np.issubdtype(status.dtype, np.integer) or status.min() < 0 or status.max() > 0xFF:
        raise ValueError(f'board_status must be bytes 0..255, got {status.tolist()}')
    payload = (
        _TIME.pack(int(device_time) & 0xFFFFFFFF)
        + status.astype(np.uint8).tobytes()
        + raw.astype('<i2').tobytes()
    )
    return encode_frame(TYPE_ARRAY, sequence, payload)


def decode_array(
    frame: wire_common.Frame, n_boards: int = N_BOARDS, slots: int = SLOTS
) -> ArrayFrame:
    """The fields of a frame the decoder accepted (type TYPE_ARRAY, checked length)."""
    if frame.type != TYPE_ARRAY or len(frame.payload) != payload_length(n_boards, slots):
        raise ValueError(
            f'not an array frame of {n_boards}x{slots} sensors: type {frame.type}, '
            f'{len(frame.payload)} payload bytes'
        )
    p = frame.payload
    status = np.frombuffer(p, dtype=np.uint8, count=n_boards, offset=4)
    raw = np.frombuffer(p, dtype='<i2', count=3 * n_boards * slots, offset=4 + n_boards)
    return ArrayFrame(
        frame.sequence,
        _TIME.unpack_from(p, 0)[0],
        status,
        raw.reshape(n_boards, slots, 3).astype(np.int16),
    )


# ---------------------------------------------------------------- board order <-> geometry order


def parse_sensor_id(sensor_id: str):
    m = _ID.match(str(sensor_id))
    if m is None:
        raise ValueError(f'sensor id {sensor_id!r} is not of the form "b<board>s<slot>"')
    return int(m.group(1)), int(m.group(2))


def wire_order(sensor_ids, n_boards: int = N_BOARDS, slots: int = SLOTS) -> np.ndarray:
    """(N,) index into the flattened board-order samples for each geometry-order sensor:
    field_geometry[k] = samples.reshape(-1, 3)[index[k]]. Every (board, slot) exactly once."""
    index = []
    for sid in sensor_ids:
        b, s = parse_sensor_id(sid)
        if not (0 <= b < n_boards and 0 <= s < slots):
            raise ValueError(
                f'sensor id {sid!r} outside the wire layout of {n_boards} boards x {slots} slots'
            )
        index.append(b * slots + s)
    index = np.asarray(index, dtype=np.intp)
    if len(index) != n_boards * slots or len(set(index.tolist())) != len(index):
        raise ValueError(
            f'sensor_ids must name each of the {n_boards}x{slots} (board, slot) pairs once, '
            f'got {len(index)} ids, {len(set(index.tolist()))} distinct'
        )
    return index


def layout_of(sensor_ids):
    """(n_boards, slots) implied by the ids "b<board>s<slot>"."""
    pairs = [parse_sensor_id(s) for s in sensor_ids]
    if not pairs:
        raise ValueError('sensor_ids is empty')
    return max(b for b, _ in pairs) + 1, max(s for _, s in pairs) + 1


# ---------------------------------------------------------------- calibration


def identity_calibration(count: int):
    return np.zeros((count, 3)), np.tile(np.eye(3), (count, 1, 1))


def calibration_from_dict(data, sensor_ids, full_scale: float, source='<dict>'):
    """(offsets (N,3) T, gains (N,3,3)) in the order of `sensor_ids`, from the parsed YAML
    {sensors: {<id>: {offset: [3 T], gain: [[3x3]]}}}; the model is b = gain @ (lsb*raw - offset).

    Every sensor must be listed once; a wrong shape, a non-finite value, an offset beyond full
    scale or an ill-conditioned gain is a ConfigError naming the file and the key."""
    if not isinstance(data, dict) or set(data) != {'sensors'}:
        raise core_config.ConfigError(
            f'{source}: expected a mapping with the single key "sensors", '
            f'got {sorted(data) if isinstance(data, dict) else data!r}'
        )
    table = data['sensors']
    if not isinstance(table, dict):
        raise core_config.ConfigError(
            f'{source}: sensors: expected a mapping of sensor id to entry, got {table!r}'
        )
    ids = list(sensor_ids)
    unknown = sorted(set(map(str, table)) - set(ids))
    missing = [s for s in ids if s not in table]
    if unknown or missing:
        raise core_config.ConfigError(
            f'{source}: sensors: unknown id(s) {unknown}, missing id(s) {missing}'
        )
    offsets = np.zeros((len(ids), 3))
    gains = np.zeros((len(ids), 3, 3))
    for k, sid in enumerate(ids):
        entry = table[sid]
        key = f'sensors.{sid}'
        if not isinstance(entry, dict) or set(entry) != {'offset', 'gain'}:
            raise core_config.ConfigError(
                f'{source}: {key}: expected keys offset and gain, got {entry!r}'
            )
        offsets[k] = core_config.vector(source, f'{key}.offset', entry['offset'], 3)
        if np.any(np.abs(offsets[k]) > full_scale):
            raise core_config.ConfigError(
                f'{source}: {key}.offset: {offsets[k].tolist()} T exceeds the full scale '
                f'{full_scale} T'
            )
        g = entry['gain']
        if not isinstance(g, list) or len(g) != 3:
            raise core_config.ConfigError(
                f'{source}: {key}.gain: expected a 3x3 list of lists, got {g!r}'
            )
        for i in range(3):
            gains[k, i] = core_config.vector(source, f'{key}.gain[{i}]', g[i], 3)
        cond = np.linalg.cond(gains[k])
        if not cond < 1e3:
            raise core_config.ConfigError(
                f'{source}: {key}.gain: condition number {cond:.3g} (singular or '
                f'nearly so; a gain/misalignment matrix is close to a rotation)'
            )
    return offsets, gains


def load_calibration(path, sensor_ids, full_scale: float):
    """Read config/array_calibration.yaml (see calibration_from_dict)."""
    return calibration_from_dict(
        core_config.read_yaml(path), sensor_ids, full_scale, source=str(path)
    )


# ---------------------------------------------------------------- conversion


@dataclasses.dataclass
class ConverterStats:
    frames: int = 0
    saturated: int = 0  # sensor-samples flagged STATUS_SATURATED
    invalid: int = 0  # sensor-samples flagged STATUS_INVALID (board error or stuck)
    stale: int = 0  # sensor-samples flagged STATUS_STALE
    stuck: int = 0  # of the invalid: identical raw for stuck_frames frames
    board_errors: int = 0  # board-frames with BOARD_I2C_ERROR
    overflows: int = 0  # board-frames with BOARD_OVERFLOW

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class ArrayConverter:
    """Raw frames -> (field (N,3) T in {W}, status (N,)) in geometry order.

    b = gain @ (lsb * raw - offset) per sensor. Status, highest priority first:
    INVALID (board I2C error; field NaN), SATURATED (a raw axis at the int16 limits or beyond
    full_scale/lsb, or a calibrated axis beyond full_scale), INVALID (stuck: the same raw
    triple in `stuck_frames` consecutive fresh frames; 0 disables), STALE (board had no new
    data), OK. State: the stuck-sensor run lengths.
    """

    def __init__(
        self,
        sensor_ids,
        lsb: float,
        full_scale: float,
        offsets=None,
        gains=None,
        stuck_frames: int = 50,
    ):
        self.sensor_ids = tuple(sensor_ids)
        self.n_boards, self.slots = layout_of(self.sensor_ids)
        self.index = wire_order(self.sensor_ids, self.n_boards, self.slots)
        self.board = self.index // self.slots
        n = len(self.index)
        if not (lsb > 0.0 and np.isfinite(lsb)):
            raise ValueError(f'lsb must be a positive number of T, got {lsb!r}')
        if not (full_scale > 0.0 and np.isfinite(full_scale)):
            raise ValueError(f'full_scale must be a positive number of T, got {full_scale!r}')
        if stuck_frames < 0 or stuck_frames == 1:
            raise ValueError(f'stuck_frames must be 0 (off) or >= 2, got {stuck_frames!r}')
        o0, g0 = identity_calibration(n)
        self.offsets = o0 if offsets is None else np.asarray(offsets, dtype=float)
        self.gains = g0 if gains is None else np.asarray(gains, dtype=float)
        if self.offsets.shape != (n, 3):
            raise ValueError(f'offsets must have shape ({n}, 3), got {self.offsets.shape}')
        if self.gains.shape != (n, 3, 3):
            raise ValueError(f'gains must have shape ({n}, 3, 3), got {self.gains.shape}')
        if not (np.all(np.isfinite(self.offsets)) and np.all(np.isfinite(self.gains))):
            raise ValueError('offsets and gains must be finite')
        self.lsb = float(lsb)
        self.full_scale = float(full_scale)
        limit = int(np.floor(self.full_scale / self.lsb))
        self.raw_hi = min(RAW_MAX, limit)
        self.raw_lo = max(RAW_MIN, -limit)
        self.stuck_frames = int(stuck_frames)
        self._last_raw = None
        self._run = np.zeros(n, dtype=np.int64)
        self._inverse = None
        self.stats = ConverterStats()

    @property
    def count(self) -> int:
        return len(self.index)

    def convert(self, frame: ArrayFrame):
        """(field (N,3) T, status (N,) uint8) of one decoded frame."""
        if frame.raw.shape != (self.n_boards, self.slots, 3):
            raise ValueError(
                f'frame has {frame.raw.shape} samples, the array needs ({self.n_boards}, '
                f'{self.slots}, 3)'
            )
        raw = frame.raw.reshape(-1, 3)[self.index]
        bs = frame.board_status[self.board]
        err = (bs & BOARD_I2C_ERROR) != 0
        fresh = ((bs & BOARD_DATA_READY) != 0) & ~err
        field = np.einsum('nij,nj->ni', self.gains, raw * self.lsb - self.offsets)
        saturated = (
            np.any(raw >= self.raw_hi, axis=1)
            | np.any(raw <= self.raw_lo, axis=1)
            | np.any(np.abs(field) > self.full_scale, axis=1)
        )
        stuck = np.zeros(self.count, dtype=bool)
        if self.stuck_frames:
            if self._last_raw is None:
                self._run = fresh.astype(np.int64)
                self._last_raw = raw.copy()
            else:
                same = np.all(raw == self._last_raw, axis=1)
                # A stale repeat neither extends nor breaks a run;
                # a fresh differing sample restarts it.
                self._run = np.where(fresh, np.where(same, self._run + 1, 1), self._run)
                self._last_raw = np.where(fresh[:, None], raw, self._last_raw)
            stuck = self._run >= self.stuck_frames
        status = np.full(self.count, STATUS_OK, dtype=np.uint8)
        status[~fresh] = STATUS_STALE
        status[stuck & ~saturated] = STATUS_INVALID
        status[saturated] = STATUS_SATURATED
        status[err] = STATUS_INVALID
        field[err] = np.nan
        st = self.stats
        st.frames += 1
        st.saturated += int(np.count_nonzero(status == STATUS_SATURATED))
        st.invalid += int(np.count_nonzero(status == STATUS_INVALID))
        st.stale += int(np.count_nonzero(status == STATUS_STALE))
        st.stuck += int(np.count_nonzero(stuck & ~saturated & ~err))
        st.board_errors += int(np.count_nonzero(frame.board_status & BOARD_I2C_ERROR))
        st.overflows += int(np.count_nonzero(frame.board_status & BOARD_OVERFLOW))
        return field, status

    def to_raw(self, field) -> np.ndarray:
        """Inverse of the calibration for the emulator: (N,3) T in {W}, geometry order ->
        (B, S, 3) int16 board order, rounded and clipped to the int16 limits; NaN -> 0."""
        field = np.asarray(field, dtype=float)
        if field.shape != (self.count, 3):
            raise ValueError(f'field must have shape ({self.count}, 3), got {field.shape}')
        if self._inverse is None:
            self._inverse = np.linalg.inv(self.gains)
        b = np.einsum('nij,nj->ni', self._inverse, np.nan_to_num(field)) + self.offsets
        counts = np.clip(np.rint(b / self.lsb), RAW_MIN, RAW_MAX).astype(np.int16)
        counts[~np.all(np.isfinite(field), axis=1)] = 0
        out = np.zeros((self.n_boards * self.slots, 3), dtype=np.int16)
        out[self.index] = counts
        return out.reshape(self.n_boards, self.slots, 3)

    def boards_of(self, sensor_mask) -> np.ndarray:
        """(B,) bool: boards holding at least one sensor of the (N,) mask."""
        out = np.zeros(self.n_boards, dtype=bool)
        out[self.board[np.asarray(sensor_mask, dtype=bool)]] = True
        return out
