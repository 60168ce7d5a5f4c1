"""serial_port.SerialReader / FrameStream without ROS, on a real pseudo-terminal and on a port
that cannot be opened: frames queued with receive times, wake-ups, summary levels, backoff."""

import os
import threading
import time
import tty

import numpy as np
import serial

from matatee_drivers import serial_port, wire_array


def poll(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return bool(pred())


def frame(seq):
    return wire_array.encode_array(
        seq, seq, np.full((9, 4, 3), seq % 100), np.full(9, wire_array.BOARD_DATA_READY)
    )


def test_frame_stream_on_a_pty_queues_frames_and_summarizes_faults():
    master, slave = os.openpty()
    tty.setraw(slave)
    woken = threading.Event()
    stream = serial_port.FrameStream(
        os.ttyname(slave),
        921600,
        wire_array.make_decoder(),
        wakeup=woken.set,
        queue_size=5,
        clock=time.time,
        read_timeout=0.05,
    )
    try:
        stream.start()
        assert poll(lambda: stream.reader.state == serial_port.STATE_OPEN)
        t0 = time.time()
        os.write(master, frame(0) + frame(1))
        assert woken.wait(5.0)
        assert poll(lambda: stream.decoder.stats.frames_ok == 2)
        got = stream.drain()
        assert [f.sequence for _, f in got] == [0, 1] and all(
            t0 <= t <= time.time() for t, _ in got
        )
        assert stream.drain() == []
        (link, lvl, msg, values), (name, flvl, fmsg, fvalues) = stream.summaries(stale_timeout=10.0)
        assert (link, lvl, name, flvl) == ('serial', 0, 'frames', 0) and values['state'] == 'open'
        # A corrupted frame: WARN once, naming the fault; OK again at the next report.
        bad = bytearray(frame(2))
        bad[50] ^= 1
        os.write(master, bytes(bad) + frame(3))
        assert poll(lambda: stream.decoder.stats.frames_ok == 3)
        _, (_, flvl, fmsg, fvalues) = stream.summaries(stale_timeout=10.0)
        assert flvl == 1 and '1 crc_errors' in fmsg and fvalues['crc_errors'] == 1
        _, (_, flvl, _, _) = stream.summaries(stale_timeout=10.0)
        assert flvl == 0
        # Frames flowing far below the expected rate: WARN.
        os.write(master, frame(4))
        assert poll(lambda: stream.decoder.stats.frames_ok == 4)
        _, (_, flvl, fmsg, _) = stream.summaries(stale_timeout=10.0, expected_rate=1e12)
        assert flvl == 1 and 'expected' in fmsg
        # The queue is bounded: the oldest frames go, counted.
        os.write(master, b''.join(frame(s) for s in range(5, 13)))
        assert poll(lambda: stream.decoder.stats.frames_ok == 12)
        assert [f.sequence for _, f in stream.drain()][-5:] == [8, 9, 10, 11, 12]
        assert stream.queue_dropped == 5  # 3, 4 were still queued: 10 frames into 5 places
        # Silence beyond stale_timeout: the link is in ERROR while open.
        (_, lvl, msg, _), _ = stream.summaries(stale_timeout=1e-6)
        assert lvl == 2 and 'no data' in msg
        # The device vanishes: the reader notices, resets the decoder, and retries.
        os.write(master, frame(13)[:100])
        assert poll(lambda: stream.decoder.pending() == 100)
        os.close(master)
        os.close(slave)
        master = slave = None
        assert poll(
            lambda: (
                stream.reader.disconnects == 1 and stream.reader.state == serial_port.STATE_WAITING
            )
        )
        assert stream.decoder.stats.truncated == 1
        (_, lvl, msg, values), _ = stream.summaries(stale_timeout=10.0)
        assert lvl == 2 and 'not open' in msg and 'read' in values['last_error']
    finally:
        stream.stop()
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)
    assert stream.reader.state == serial_port.STATE_STOPPED


def test_backoff_doubles_to_the_cap_and_resets_once_data_flows():
    attempts = []

    class Flaky:
        """Fails to open `fail` times, then opens and delivers one chunk, then fails to read."""

        fail = 6

        def __init__(self, **kwargs):
            attempts.append((time.monotonic(), kwargs))
            if len(attempts) <= Flaky.fail:
                raise serial.SerialException('no such device')
            self.reads = 0

        @property
        def in_waiting(self):
            return 0

        def read(self, n):
            self.reads += 1
            if self.reads == 1:
                return b'\x00'
            raise serial.SerialException('device disconnected')

        def close(self):
            pass

        def cancel_read(self):
            pass

    seen = []
    reader = serial_port.SerialReader(
        '/dev/fake',
        9600,
        lambda t, d: seen.append(d),
        serial_factory=Flaky,
        reconnect_min=0.01,
        reconnect_max=0.04,
    )
    delays = []
    try:
        reader.start()
        assert poll(lambda: reader.disconnects >= 1)
        delays = [b[0] - a[0] for a, b in zip(attempts, attempts[1:])]
    finally:
        reader.stop()
    assert attempts[0][1] == dict(port='/dev/fake', baudrate=9600, timeout=0.1, exclusive=True)
    assert reader.open_failures == Flaky.fail and reader.opens >= 1 and seen[0] == b'\x00'
    # Waits before attempts 2..7: 0.01, 0.02, 0.04, 0.04, 0.04, 0.04 (never shorter than scheduled).
    scheduled = [0.01, 0.02, 0.04, 0.04, 0.04, 0.04]
    assert all(d >= s * 0.99 for d, s in zip(delays, scheduled))
    assert reader.retry_delay == 0.01  # data flowed on the last connection: back to the minimum
    assert reader.state == serial_port.STATE_STOPPED
