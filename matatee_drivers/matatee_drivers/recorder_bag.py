"""The recorder's bag writer: serialized messages into a rosbag2 bag (metadata version 9, MCAP
storage) on a thread of its own, so DDS callbacks only append to a queue.

ROS-free (no rclpy): the node hands in topic names, type names, rosbags Qos profiles and CDR
bytes. Writing uses rosbags' rosbag2 Writer; chunks are closed by size (chunk_size) or age
(flush_period) and flushed to the OS at once, so a SIGKILL loses at most the open chunk and
`matatee bag repair` recovers everything before it.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from matatee_core.bags import types as bag_types

_STOP = object()


@dataclass
class TopicStats:
    topic: str
    msgtype: str
    messages: int = 0
    bytes: int = 0


@dataclass
class WriterStats:
    messages: int = 0
    bytes: int = 0
    dropped: int = 0
    chunks: int = 0
    topics: dict = field(default_factory=dict)  # topic -> TopicStats
    error: str = ''


class BagWriter:
    """One bag being written. put() is thread-safe and cheap; everything else runs on the
    writer thread, in the order called.

    Args:
        path: the bag directory to create (must not exist).
        chunk_size: bytes of uncompressed messages per MCAP chunk.
        flush_period: s; a chunk older than this is closed even if not full (0 = size only).
        compression: 'none' or 'zstd' (MCAP chunk compression).
        max_queue: messages waiting beyond this are dropped and counted.
        custom_data: str -> str written into metadata.yaml's custom_data.
    """

    def __init__(
        self,
        path,
        *,
        chunk_size=256 * 1024,
        flush_period=1.0,
        compression='none',
        max_queue=200_000,
        custom_data=None,
        store=None,
    ):
        if not 1024 <= chunk_size <= 1 << 20:
            # rosbags closes a chunk at 1 MiB by itself.
            raise ValueError(f'chunk_size must be in [1024, 1048576] bytes, got {chunk_size!r}')
        if flush_period < 0.0:
            raise ValueError(f'flush_period must be >= 0 s, got {flush_period!r}')
        if compression not in ('none', 'zstd'):
            raise ValueError(f"compression must be 'none' or 'zstd', got {compression!r}")
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.flush_period = float(flush_period)
        self.max_queue = int(max_queue)
        self.stats = WriterStats()
        self._store = store if store is not None else bag_types.typestore()
        self._queue = queue.SimpleQueue()
        self._handles = {}  # topic -> handle (int), set by add_topic
        self._connections = []  # handle -> rosbags Connection (writer thread only)
        self._lock = threading.Lock()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == 'zstd':
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for k, v in (custom_data or {}).items():
            self._writer.set_custom_data(str(k), str(v))
        self._writer.open()
        self._chunk_opened = None  # monotonic time the open chunk got its first message
        self._closed = False
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ any thread

    def add_topic(self, topic: str, msgtype: str, qos_profiles=()) -> int:
        """Register a topic; returns the handle for put(). msgtype 'pkg/msg/Type'.

        Raises bag_types.BagTypeError when the type is unknown (nothing to embed as schema).
        """
        msgtype = bag_types.normalize_type(msgtype)
        with self._lock:
            if topic in self._handles:
                raise ValueError(f'topic {topic!r} already added')
            msgdef = bag_types.message_definition(msgtype, self._store)
            digest = bag_types.type_hash(msgtype, self._store)
            handle = len(self._handles)
            self._handles[topic] = handle
            self.stats.topics[topic] = TopicStats(topic, msgtype)
        self._queue.put(('topic', handle, topic, msgtype, msgdef, digest, tuple(qos_profiles)))
        return handle

    def put(self, handle: int, timestamp_ns: int, data: bytes) -> bool:
        """Queue one serialized message; False (and counted) if the queue is full."""
        if self._closed or self._queue.qsize() >= self.max_queue:
            self.stats.dropped += 1
            return False
        self._queue.put((handle, timestamp_ns, data))
        return True

    @property
    def queue_length(self) -> int:
        return self._queue.qsize()

    def close(self, timeout=30.0):
        """Write what is queued, close the MCAP and write metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout)

    # ------------------------------------------------------------ writer thread

    def _run(self):
        writer = self._writer
        conns = self._connections
        get = self._queue.get
        try:
            while True:
                timeout = self.flush_period if self.flush_period > 0.0 else None
                try:
                    item = get(timeout=timeout)
                except queue.Empty:
                    self._maybe_flush()
                    continue
                if item is _STOP:
                    break
                if len(item) == 3:
                    handle, t, data = item
                    writer.write(conns[handle], t, data)
                    st = self.stats.topics[conns[handle].topic]
                    st.messages += 1
                    st.bytes += len(data)
                    self.stats.messages += 1
                    self.stats.bytes += len(data)
                    if self._chunk_opened is None:
                        self._chunk_opened = time.monotonic()
                    self._maybe_flush()
                else:
                    _, handle, topic, msgtype, msgdef, digest, qos = item
                    conn = writer.add_connection(
                        topic, msgtype, msgdef=msgdef, rihs01=digest, offered_qos_profiles=list(qos)
                    )
                    while len(conns) <= handle:
                        conns.append(None)
                    conns[handle] = conn
            self._flush_chunk()
            writer.close()
        except Exception as exc:  # a full disk, say: keep what is flushed, report it
            self._closed = True
            self.stats.error = f'{type(exc).__name__}: {exc}'
            try:
                writer.abort()
            except Exception:
                pass

    def _maybe_flush(self):
        storage = self._writer.storage
        if storage.chunk.bio.tell() >= self.chunk_size:
            self._flush_chunk()
        elif (
            self.flush_period > 0.0
            and self._chunk_opened is not None
            and time.monotonic() - self._chunk_opened >= self.flush_period
        ):
            self._flush_chunk()

    def _flush_chunk(self):
        storage = self._writer.storage
        # A chunk with only schema/channel records waits for its first message: an index
        # entry with no messages has no time range.
        if storage.chunk.msgs:
            storage.close_chunk()
        self.stats.chunks = len(storage.chunks)
        storage.bio.flush()
        self._chunk_opened = None
