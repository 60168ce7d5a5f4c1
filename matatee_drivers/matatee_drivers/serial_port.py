"""A serial port read on a background thread that survives the device vanishing, and the
frame stream the driver nodes build on it. ROS-free (pyserial + threading).

The thread blocks in read() (with a timeout, so stop() is prompt; no busy loop), decodes what
arrives, queues the good frames with their host receive time and calls `wakeup()` (the node
passes a guard condition's trigger, so the executor runs the publisher as soon as a frame is
complete). On any error it closes the port and reopens it with exponential backoff, capped.
"""

from __future__ import annotations

import collections
import threading
import time

import serial

STATE_STARTING = 'starting'
STATE_OPEN = 'open'
STATE_WAITING = 'waiting'  # not open; the next attempt is scheduled
STATE_STOPPED = 'stopped'


class SerialReader:
    """Owns the port and the reader thread; calls on_data(host_time, bytes) from the thread and
    on_disconnect() when an open port is lost."""

    def __init__(
        self,
        port: str,
        baud: int,
        on_data,
        *,
        on_disconnect=None,
        clock=time.time,
        reconnect_min: float = 0.1,
        reconnect_max: float = 2.0,
        read_timeout: float = 0.1,
        exclusive: bool = True,
        serial_factory=serial.Serial,
    ):
        if not port:
            raise ValueError('port must name a device, got an empty string')
        if not int(baud) > 0:
            raise ValueError(f'baud must be > 0, got {baud!r}')
        if not 0.0 < reconnect_min <= reconnect_max:
            raise ValueError(
                f'need 0 < reconnect_min <= reconnect_max, got {reconnect_min!r}, {reconnect_max!r}'
            )
        if not read_timeout > 0.0:
            raise ValueError(f'read_timeout must be > 0 s, got {read_timeout!r}')
        self.port = str(port)
        self.baud = int(baud)
        self._on_data = on_data
        self._on_disconnect = on_disconnect
        self._clock = clock
        self.reconnect_min = float(reconnect_min)
        self.reconnect_max = float(reconnect_max)
        self._read_timeout = float(read_timeout)
        self._exclusive = bool(exclusive)
        self._factory = serial_factory
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._ser = None
        self._thread = None
        # Status, read by the node's diagnostics (plain values; torn reads are harmless).
        self.state = STATE_STARTING
        self.opens = 0
        self.open_failures = 0
        self.disconnects = 0
        self.bytes_read = 0
        self.last_error = ''
        self.retry_delay = self.reconnect_min
        self.last_data = None  # time.monotonic() of the last bytes
        self.opened_at = None

    def start(self):
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._run, name=f'serial {self.port}', daemon=True
            )
            self._thread.start()

    def stop(self, timeout: float = 2.0):
        self._stop.set()
        with self._lock:
            ser = self._ser
        if ser is not None:
            try:
                ser.cancel_read()
            except Exception:  # noqa: BLE001 - best effort; the read times out anyway
                pass
        if self._thread is not None:
            self._thread.join(timeout)
        self._close()
        self.state = STATE_STOPPED

    def _close(self):
        with self._lock:
            ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - the device may already be gone
                pass

    def _open(self) -> bool:
        try:
            ser = self._factory(
                port=self.port,
                baudrate=self.baud,
                timeout=self._read_timeout,
                exclusive=self._exclusive,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self.open_failures += 1
            self.last_error = f'open {self.port}: {exc}'
            self.state = STATE_WAITING
            return False
        with self._lock:
            self._ser = ser
        self.opens += 1
        self.opened_at = time.monotonic()
        self.state = STATE_OPEN
        return True

    def _run(self):
        delay = self.reconnect_min
        got_data = False
        while not self._stop.is_set():
            if self._ser is None:
                if not self._open():
                    self.retry_delay = delay
                    if self._stop.wait(delay):
                        break
                    delay = min(2.0 * delay, self.reconnect_max)
                    continue
                got_data = False
            ser = self._ser
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial's state after a concurrent close in stop().
                if self._stop.is_set():
                    break
                self.disconnects += 1
                self.last_error = f'read {self.port}: {exc}'
                self._close()
                self.state = STATE_WAITING
                if self._on_disconnect is not None:
                    self._on_disconnect()
                # A port that opens and fails again without delivering data backs off too.
                delay = self.reconnect_min if got_data else min(2.0 * delay, self.reconnect_max)
                self.retry_delay = delay
                if self._stop.wait(delay):
                    break
                continue
            if data:
                if not got_data:
                    got_data = True
                    delay = self.reconnect_min
                    self.retry_delay = delay
                t = self._clock()
                self.bytes_read += len(data)
                self.last_data = time.monotonic()
                self._on_data(t, data)


class FrameStream:
    """Serial bytes -> decoded frames, queued for the node with their host receive time.

    `decoder` is a wire_common.FrameDecoder; `wakeup()` is called (from the reader thread)
    after frames were queued. The queue is bounded: when the node falls behind, the oldest
    frames are dropped and counted, so what is published stays fresh.
    """

    def __init__(self, port, baud, decoder, *, wakeup=None, queue_size: int = 200, **reader_args):
        if queue_size < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size!r}')
        self.decoder = decoder
        self.wakeup = wakeup
        self.queue_size = int(queue_size)
        self.queue_dropped = 0
        self._queue = collections.deque()
        self._qlock = threading.Lock()
        self._last_summary = (None, None)  # (frame counters, monotonic time) at the last summary
        self.reader = SerialReader(
            port, baud, self._on_data, on_disconnect=self._on_disconnect, **reader_args
        )

    def start(self):
        self.reader.start()

    def stop(self):
        self.reader.stop()

    def _on_data(self, t, data):
        frames = self.decoder.feed(data)
        if not frames:
            return
        with self._qlock:
            for f in frames:
                if len(self._queue) >= self.queue_size:
                    self._queue.popleft()
                    self.queue_dropped += 1
                self._queue.append((t, f))
        if self.wakeup is not None:
            try:
                self.wakeup()
            except Exception:  # noqa: BLE001 - the node is shutting down
                pass

    def _on_disconnect(self):
        self.decoder.reset()

    def drain(self) -> list:
        """Every queued (host_time, Frame), oldest first."""
        with self._qlock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def link_values(self) -> dict:
        r = self.reader
        since = None if r.last_data is None else time.monotonic() - r.last_data
        return {
            'port': r.port,
            'baud': r.baud,
            'state': r.state,
            'opens': r.opens,
            'open_failures': r.open_failures,
            'disconnects': r.disconnects,
            'bytes_read': r.bytes_read,
            'retry_delay': r.retry_delay,
            'seconds_since_data': -1.0 if since is None else since,
            'last_error': r.last_error or '-',
        }

    def frame_values(self) -> dict:
        values = self.decoder.stats.as_dict()
        values['queue_dropped'] = self.queue_dropped
        return values

    def summaries(self, stale_timeout: float, expected_rate: float = 0.0):
        """[(concern, level, message, values)] for /diagnostics; level 0 OK, 1 WARN, 2 ERROR
        (diagnostic_msgs/DiagnosticStatus values). Frame faults since the previous call WARN, so
        does a frame rate below half of `expected_rate` (Hz; 0 = not checked) while frames flow."""
        now = time.monotonic()
        link = self.link_values()
        frames = self.frame_values()
        r = self.reader
        if r.state != STATE_OPEN:
            link_level, link_msg = (
                2,
                f'{r.port} not open, retry in {r.retry_delay:.2g} s: {r.last_error or "-"}',
            )
        elif r.last_data is None or now - r.last_data > stale_timeout:
            since = now - (r.last_data if r.last_data is not None else r.opened_at or now)
            link_level, link_msg = 2, f'{r.port} open, no data for {since:.2g} s'
        else:
            link_level, link_msg = 0, f'{r.port} open'
        last, last_t = self._last_summary
        dt = None if last_t is None else now - last_t
        rate = 0.0 if not dt else (frames['frames_ok'] - last['frames_ok']) / dt
        frames['rate'] = rate
        faults = (
            'crc_errors',
            'truncated',
            'bad_headers',
            'garbage_bytes',
            'sequence_gaps',
            'sequence_resets',
            'queue_dropped',
        )
        new = {k: frames[k] - (last[k] if last else 0) for k in faults}
        new = {k: v for k, v in new.items() if v}
        self._last_summary = (frames, now)
        if new:
            frame_level = 1
            frame_msg = 'new faults: ' + ', '.join(f'{v} {k}' for k, v in new.items())
        elif expected_rate > 0.0 and 0.0 < rate < 0.5 * expected_rate:
            frame_level, frame_msg = 1, f'{rate:.1f} frames/s, expected {expected_rate:g}'
        else:
            frame_level, frame_msg = 0, f'{rate:.1f} frames/s'
        return [('serial', link_level, link_msg, link), ('frames', frame_level, frame_msg, frames)]
