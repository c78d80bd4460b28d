"""LogWriter: streams a canonical ctxlog MCAP file, atomically (``*.part`` then rename).

Kinematics and scalar series are written in bulk: each call encodes its samples with numpy into
one MCAP chunk per ~``chunk_size`` bytes (with its message index), so a 1 kHz log costs no Python
work per sample. Video frames are gathered per camera into chunks of their own, stored
uncompressed where compression would gain little (see :meth:`LogWriter.add_frame`). Everything
else (labels, events, logs) goes message by message through :class:`ctxlog.log.mcapio.McapWriter`,
which writes ``mcap.writer.Writer``'s bytes and takes the bulk chunks too.
"""

from __future__ import annotations

import json
import os
import threading
import time
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import zstandard
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Event_pb2 import Event
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_protobuf.schema import build_file_descriptor_set

from .. import __version__
from ..errors import OutputError
from .errors import LogWriteError
from .mcapio import (
    MESSAGE_FIXED,
    MESSAGE_HEAD,
    McapWriter,
    chunk_head,
    encode_records,
    message_head,
    message_head_dtype,
    message_index_record,
)
from .schemas import (
    EVENT_SCHEMA,
    IMAGE_SCHEMA,
    KINEMATICS_SCHEMA,
    LABEL_SCHEMA,
    LOG_SCHEMA,
    SCALAR_SCHEMA,
    Kinematics,
    KinLayout,
    Labels,
    encode_label,
    encode_scalars,
    file_descriptor_set_bytes,
)

_FOXGLOVE = {IMAGE_SCHEMA: CompressedImage, EVENT_SCHEMA: Event, LOG_SCHEMA: Log}


class _KinRows:
    """Samples ``start:stop`` of ``kin`` standing in for their encoded uint8[n, L] rows: the
    bytes are written by :meth:`fill` into the chunk buffer, saving a copy."""

    def __init__(self, layout: KinLayout, kin: Kinematics, start: int, stop: int) -> None:
        self.layout, self.kin, self.start, self.stop = layout, kin, start, stop
        self.shape = (stop - start, layout.length)

    def __getitem__(self, sl: slice) -> _KinRows:
        a, b, _ = sl.indices(self.shape[0])
        return _KinRows(self.layout, self.kin, self.start + a, self.start + b)

    def fill(self, out: np.ndarray) -> None:
        out[:] = self.layout.template
        self.layout.encode_into(self.kin, out, self.start)


_MAX_PENDING = 8  # bulk chunks (~1 MiB each) compressing at once, bounds memory
# A frame chunk is stored compressed only when that makes it at most this fraction of its size
FRAME_STORE_RATIO = 0.9


LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}


def _replace(part: Path, path: Path) -> None:
    """``os.replace(part, path)``; a file ``path`` replaced is freed on a thread: releasing a
    large file's blocks takes milliseconds that the caller need not wait for. The old file is
    first linked under a hidden name, so the rename itself frees nothing; the thread is not a
    daemon (the interpreter waits for it at exit)."""
    old = path.with_name(f".{path.name}.replaced-{os.getpid()}-{threading.get_ident()}")
    try:
        os.link(path, old)
    except OSError:  # no old file, or no hard links here: a plain replace
        os.replace(part, path)
        return
    try:
        os.replace(part, path)
    except BaseException:
        old.unlink(missing_ok=True)
        raise
    threading.Thread(target=old.unlink, kwargs={"missing_ok": True}, name="ctxlog-free-replaced").start()


def part_path(path: Path) -> Path:
    """The temporary file a writer fills before renaming it to ``path``."""
    return path.with_name(path.name + ".part")


def write_text_atomic(path: str | os.PathLike[str], text: str, *, overwrite: bool = False) -> Path:
    """Write a text file (JSON, Markdown) through ``path.part`` and a rename, so a reader never
    sees half of it; a failed write leaves no ``.part``. Refuses an existing ``path`` unless
    ``overwrite``, and a missing directory."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputError(f"{path}: exists (pass --force to replace it)")
    if not path.parent.is_dir():
        raise OutputError(f"{path}: directory {path.parent} does not exist")
    part = part_path(path)
    try:
        part.write_text(text)
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)
    return path


class LogWriter:
    """Writes a canonical log. Use as a context manager; the file appears only on success.

    Args:
        path: destination ``.mcap`` file.
        overwrite: replace an existing file (default: refuse).
        chunk_size: target uncompressed chunk size in bytes.
        compression: "zstd" (default), "lz4" or "none".
        zstd_level: zstd level of the bulk (kinematics/scalar) chunks; 3 is fast, 19 is ~15%
            smaller on 1 kHz kinematics (used for the shipped sample logs).
        frame_chunks: video frames in chunks of their own camera (see :meth:`add_frame`);
            False writes them through ``mcap``'s shared chunks, the layout of logs written before
            (the shipped sample logs keep it, so that they regenerate bit for bit).
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False,
                 chunk_size: int = 1 << 20, compression: str = "zstd",
                 library: str | None = None, zstd_level: int = 3, frame_chunks: bool = True) -> None:
        self.path = Path(path)
        self.overwrite = overwrite
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.library = library or f"ctxlog/{__version__}"
        self.frame_chunks = frame_chunks
        self._w: McapWriter | None = None
        self._schemas: dict[str, int] = {}
        self._schema_records: dict[int, Schema] = {}
        self._channels: dict[str, int] = {}
        self._channel_records: dict[int, Channel] = {}
        self._layouts: dict[str, KinLayout] = {}
        self._seq: dict[int, int] = {}
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._zstd_level = zstd_level
        self._threads = max(1, min(2, os.cpu_count() or 1))  # bulk-chunk compression threads
        self._executor: Any = None
        self._tls = threading.local()
        self._pending: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, Any]] = []
        self._sync_thread: threading.Thread | None = None
        self._frame_bufs: dict[int, list[tuple[int, int, bytes]]] = {}  # frames waiting for their chunk
        self._frame_bytes: dict[int, int] = {}

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self) -> LogWriter:
        if self.path.exists() and not self.overwrite:
            raise LogWriteError(f"{self.path}: exists (pass --force to replace it)")
        if not self.path.parent.is_dir():
            raise LogWriteError(f"{self.path}: directory {self.path.parent} does not exist")
        self._part = part_path(self.path)
        self._fh = open(self._part, "wb")  # noqa: SIM115 - closed in close()/abort()
        comp = {"zstd": "zstd", "lz4": "lz4", "none": ""}[self.compression]
        self._w = McapWriter(self._fh, chunk_size=self.chunk_size, compression=comp)
        self._w.start(profile="ctxlog", library=self.library)
        return self

    def close(self) -> Path:
        """Finish the MCAP (summary, footer), fsync and rename into place."""
        if self._w is None:
            raise LogWriteError(f"{self.path}: writer is not open")
        self._flush_all_frames()
        self._drain()
        self._shutdown_pool()
        self._w.finish()
        self._fh.flush()
        self._join_sync()
        os.fsync(self._fh.fileno())
        self._fh.close()
        self._w = None
        _replace(self._part, self.path)
        return self.path

    def sync_in_background(self) -> None:
        """Flush what is written so far and fsync it on a thread while the caller goes on
        (e.g. waits for a worker): :meth:`close` then syncs only the rest. A copy-through's
        bulk thus reaches the disk off the critical path."""
        self._flush_all_frames()
        self._drain()
        self._fh.flush()
        self._join_sync()
        fd = self._fh.fileno()
        self._sync_thread = threading.Thread(target=os.fsync, args=(fd,), name="ctxlog-fsync", daemon=True)
        self._sync_thread.start()

    def start_sync(self) -> None:
        """Hand the bytes written so far to the OS and fsync them on a thread, unless an fsync
        started here is still running; returns at once (bulk chunks still compressing stay
        queued, nothing is drained). A stream calls this after each block, so the disk writes
        overlap the rest of the work and :meth:`close` syncs only the tail. Call it from the
        thread that writes."""
        if self._sync_thread is not None and self._sync_thread.is_alive():
            return
        self._join_sync()
        self._fh.flush()
        fd = self._fh.fileno()
        self._sync_thread = threading.Thread(target=os.fsync, args=(fd,), name="ctxlog-fsync", daemon=True)
        self._sync_thread.start()

    def _join_sync(self) -> None:
        t, self._sync_thread = self._sync_thread, None
        if t is not None:
            t.join()

    def abort(self) -> None:
        """Drop the partial output."""
        self._join_sync()
        self._shutdown_pool()
        if self._w is not None:
            self._fh.close()
            self._w = None
        part = part_path(self.path)
        if part.exists():
            part.unlink()

    def __enter__(self) -> LogWriter:
        return self.open()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        if et is None:
            try:
                self.close()
            except BaseException:  # a failed finish leaves no half-written .part behind
                self.abort()
                raise
        else:
            self.abort()

    @property
    def writer(self) -> McapWriter:
        if self._w is None:
            raise LogWriteError(f"{self.path}: writer is not open (use `with LogWriter(...)`)")
        self._drain()  # bulk chunks still compressing go first: records stay in call order
        return self._w

    # -- registration ------------------------------------------------------------------------

    def schema_id(self, name: str) -> int:
        """Register a known schema once (ctxlog.* or foxglove.*) and return its id."""
        if name not in self._schemas:
            if name.startswith("ctxlog."):
                data = file_descriptor_set_bytes()
            else:
                data = build_file_descriptor_set(_FOXGLOVE[name]).SerializeToString()
            self.register_schema(name, SchemaEncoding.Protobuf, data)
        return self._schemas[name]

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self.writer.register_schema(name, encoding, data)
        self._schemas[name] = sid
        self._schema_records[sid] = Schema(id=sid, name=name, encoding=encoding, data=data)
        return sid

    def channel_id(self, topic: str, schema: str, metadata: Mapping[str, str] | None = None,
                   encoding: str = MessageEncoding.Protobuf) -> int:
        """Register ``topic`` once; later calls return the same id."""
        if topic not in self._channels:
            sid = self.schema_id(schema)
            meta = {str(k): str(v) for k, v in (metadata or {}).items()}
            self.register_channel(topic, encoding, sid, meta)
        return self._channels[topic]

    def register_channel(self, topic: str, encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        if topic in self._channels:
            raise LogWriteError(f"{self.path}: channel {topic!r} registered twice")
        cid = self.writer.register_channel(topic, encoding, schema_id, dict(metadata))
        self._channels[topic] = cid
        self._channel_records[cid] = Channel(id=cid, topic=topic, message_encoding=encoding,
                                             schema_id=schema_id, metadata=dict(metadata))
        self._seq[cid] = 0
        return cid

    # -- bulk fixed-layout series ------------------------------------------------------------

    def write_kinematics(self, topic: str, kin: Kinematics,
                         metadata: Mapping[str, str] | None = None) -> None:
        """Append samples to a kinematics channel (call repeatedly to stream blocks).

        The first call fixes the channel's fields; ``metadata`` (arm, robot, source rate, ...)
        is stored on the channel next to the field list and units.
        """
        if len(kin) == 0:
            return
        layout = self._layouts.get(topic)
        if layout is None:
            layout = KinLayout.build(kin.present, kin.n_joints)
            self._layouts[topic] = layout
            meta = dict(layout.channel_metadata()) | dict(metadata or {})
            self.channel_id(topic, KINEMATICS_SCHEMA, meta)
        elif kin.present != layout.fields or kin.n_joints != layout.n_joints:
            raise LogWriteError(f"{topic}: block carries {kin.present} with {kin.n_joints} joints, "
                                f"channel was opened with {layout.fields} / {layout.n_joints}")
        layout.check(kin)  # before any chunk is written
        # encoded straight into each chunk's payload buffer (no intermediate uint8[n, L] array)
        self.write_fixed(topic, kin.t_ns, _KinRows(layout, kin, 0, len(kin)))  # type: ignore[arg-type]

    def write_scalars(self, topic: str, t_ns: np.ndarray, values: np.ndarray,
                      metadata: Mapping[str, str] | None = None) -> None:
        """Append a scalar series (``ctxlog.Scalar``); state its unit in ``metadata['unit']``."""
        t_ns = np.asarray(t_ns, np.int64)
        if len(t_ns) == 0:
            return
        self.channel_id(topic, SCALAR_SCHEMA, {"layout": "ctxlog-fixed-v1", **(metadata or {})})
        self.write_fixed(topic, t_ns, encode_scalars(t_ns, np.asarray(values, np.float64)))

    def write_fixed(self, topic: str, t_ns: np.ndarray, rows: np.ndarray) -> None:
        """Write pre-encoded messages (uint8[n, L]) on a registered channel as whole chunks."""
        cid = self._channels[topic]
        n, length = rows.shape
        per_chunk = max(1, self.chunk_size // (MESSAGE_HEAD + length))
        spans = [(s, min(n, s + per_chunk)) for s in range(0, n, per_chunk)]
        if self.compression == "zstd" and self._threads > 1:
            # zstd and crc32 release the GIL: chunks are compressed on the pool (one
            # single-threaded compressor per thread, so every chunk's bytes equal a serial run's)
            # while the caller goes on; they are written in submission order, at the latest
            # before any other record (see `writer` and close()), so the file is unchanged.
            for s, e in spans:
                payload, offsets = self._bulk_payload(cid, t_ns[s:e], rows[s:e])
                fut = self._pool().submit(self._compress_zstd, payload)
                self._pending.append((cid, np.array(t_ns[s:e]), payload, offsets, fut))
                while self._pending and (len(self._pending) > _MAX_PENDING
                                         or self._pending[0][4].done()):
                    self._emit_pending()
            return
        self._drain()
        for s, e in spans:
            self._bulk_chunk(cid, t_ns[s:e], rows[s:e])

    def _emit_pending(self) -> None:
        cid, t, payload, offsets, fut = self._pending.pop(0)
        data, crc = fut.result()
        self._bulk_emit(cid, t, payload, offsets, "zstd", data, crc)

    def _drain(self) -> None:
        """Write every chunk still being compressed, in order."""
        while self._pending:
            self._emit_pending()

    def _pool(self) -> Any:
        if self._executor is None:
            from concurrent.futures import ThreadPoolExecutor

            self._executor = ThreadPoolExecutor(self._threads, thread_name_prefix="ctxlog-zstd")
        return self._executor

    def _compress_zstd(self, payload: np.ndarray) -> tuple[bytes, int]:
        """(zstd frame, crc32) of one chunk payload, on a pool thread (both release the GIL)."""
        z = getattr(self._tls, "zstd", None)
        if z is None:
            z = self._tls.zstd = zstandard.ZstdCompressor(level=self._zstd_level)
        return z.compress(payload.data), zlib.crc32(payload.data)

    def _shutdown_pool(self) -> None:
        self._pending.clear()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def _bulk_payload(self, cid: int, t_ns: np.ndarray, rows: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The uncompressed chunk records (schema + channel, then one Message record per row) in
        one uint8 buffer, and each message's offset in it."""
        n, length = rows.shape
        rl = MESSAGE_HEAD + length
        head = self._chunk_head(cid)
        hl = len(head)
        payload = np.empty(hl + n * rl, np.uint8)
        payload[:hl] = np.frombuffer(head, np.uint8)
        rec = payload[hl:].reshape(n, rl)
        if n:
            hdr = rec.view(message_head_dtype(rl)).reshape(n)
            hdr["op"] = Opcode.MESSAGE
            hdr["len"] = MESSAGE_FIXED + length
            hdr["cid"] = cid
            seq0 = self._seq[cid]
            hdr["seq"] = (np.arange(seq0, seq0 + n, dtype=np.int64) & 0xFFFFFFFF).astype("<u4")
            tu = np.asarray(t_ns, np.int64).astype("<u8")
            hdr["log"] = tu
            hdr["pub"] = tu
            if isinstance(rows, _KinRows):
                rows.fill(rec[:, MESSAGE_HEAD:])
            else:
                rec[:, MESSAGE_HEAD:] = rows
        self._seq[cid] = self._seq[cid] + n
        offsets = hl + np.arange(n, dtype=np.uint64) * np.uint64(rl)
        return payload, offsets

    def _chunk_head(self, cid: int) -> bytes:
        """The Schema and Channel records a chunk of ``cid`` starts with: each chunk ctxlog
        writes stands alone for streaming readers and for `ctxlog recover`."""
        ch = self._channel_records[cid]
        if ch.schema_id:
            return encode_records(self._schema_records[ch.schema_id], ch)
        return encode_records(ch)

    def _compressed(self, data: Any, store_ratio: float | None = None) -> tuple[str, bytes]:
        """(compression name, bytes) of a chunk payload with this writer's compression; with
        ``store_ratio``, stored as is unless compressing makes it at most that fraction."""
        if self.compression == "zstd":
            name, out = "zstd", self._zstd.compress(data)
        elif self.compression == "lz4":
            import lz4.frame

            name, out = "lz4", lz4.frame.compress(bytes(data))
        else:
            return "", bytes(data)
        if store_ratio is not None and len(out) > store_ratio * len(data):
            return "", bytes(data)
        return name, out

    def _bulk_chunk(self, cid: int, t_ns: np.ndarray, rows: np.ndarray) -> None:
        payload, offsets = self._bulk_payload(cid, t_ns, rows)
        comp_name, data = self._compressed(payload.data)
        self._bulk_emit(cid, t_ns, payload, offsets, comp_name, data)

    def _bulk_emit(self, cid: int, t_ns: np.ndarray, payload: np.ndarray, offsets: np.ndarray,
                   comp_name: str, data: bytes, crc: int | None = None) -> None:
        """Append one chunk (compressed ``data`` of ``payload``) with its message index."""
        w = self._w
        if w is None:
            raise LogWriteError(f"{self.path}: writer is not open (use `with LogWriter(...)`)")
        t_start, t_end = int(t_ns.min()), int(t_ns.max())
        if crc is None:
            crc = zlib.crc32(payload.data)
        head = chunk_head(t_start, t_end, len(payload), crc, comp_name, len(data))
        # the open per-message chunk is written first (add_chunk), so records stay in call order
        w.add_chunk((head, data), message_index_record(cid, t_ns, offsets), start_ns=t_start, end_ns=t_end,
                    uncompressed_size=len(payload), compression=comp_name, compressed_size=len(data),
                    index_offsets={cid: 0}, counts={cid: len(offsets)})

    def append_raw_chunk(self, ci: ChunkIndex, chunk_record: bytes, index_records: bytes,
                         counts: Mapping[int, int]) -> None:
        """Append a chunk record and its message-index records copied verbatim from another
        MCAP (``ci`` is its index there; ``counts`` messages per channel id). The channel ids
        inside must be this file's; offsets are re-based to where the bytes land here."""
        w = self.writer  # writes any pending bulk chunk first
        mi_old = min(ci.message_index_offsets.values())
        w.add_chunk((chunk_record,), index_records, start_ns=ci.message_start_time, end_ns=ci.message_end_time,
                    uncompressed_size=ci.uncompressed_size, compression=ci.compression,
                    compressed_size=ci.compressed_size,
                    index_offsets={c: o - mi_old for c, o in ci.message_index_offsets.items()}, counts=counts)

    # -- per-message channels ----------------------------------------------------------------

    def add_message(self, topic: str, t_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        """Raw message on a registered channel."""
        cid = self._channels[topic]
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self.writer.add_message(cid, int(t_ns), data,
                                int(t_ns if publish_ns is None else publish_ns), seq & 0xFFFFFFFF)

    def add_frame(self, topic: str, t_ns: int, data: bytes, *, frame_id: str = "",
                  fmt: str = "jpeg", metadata: Mapping[str, str] | None = None) -> None:
        """One compressed video frame (``foxglove.CompressedImage``) at its capture time.

        Frames go into chunks of their own channel (~``chunk_size`` bytes, with their message
        index); a chunk is stored uncompressed when zstd / lz4 would save less than
        ``1 - FRAME_STORE_RATIO`` of it (JPEG data is entropy-coded already: at 640x480 zstd saves
        ~7% and costs every reader a decompression), compressed otherwise (small frames repeat
        their JPEG tables: zstd saves ~30% at 192x144)."""
        cid = self.channel_id(topic, IMAGE_SCHEMA, metadata)
        img = CompressedImage(frame_id=frame_id, format=fmt, data=data)
        img.timestamp.FromNanoseconds(int(t_ns))
        payload = img.SerializeToString()
        if not self.frame_chunks:
            self.add_message(topic, t_ns, payload)
            return
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        buf = self._frame_bufs.setdefault(cid, [])
        buf.append((int(t_ns), seq & 0xFFFFFFFF, payload))
        self._frame_bytes[cid] = self._frame_bytes.get(cid, 0) + len(payload) + MESSAGE_HEAD
        if self._frame_bytes[cid] >= self.chunk_size:
            self._flush_frames(cid)

    def _flush_frames(self, cid: int) -> None:
        """Write the buffered frames of channel ``cid`` as one chunk."""
        buf = self._frame_bufs.pop(cid, [])
        self._frame_bytes.pop(cid, None)
        if not buf:
            return
        parts = [self._chunk_head(cid)]
        offsets = np.empty(len(buf), np.uint64)
        pos = len(parts[0])
        for k, (t, seq, payload) in enumerate(buf):
            offsets[k] = pos
            parts.append(message_head(cid, seq, t, t, len(payload)))
            parts.append(payload)
            pos += MESSAGE_HEAD + len(payload)
        raw = b"".join(parts)
        comp_name, data = self._compressed(raw, FRAME_STORE_RATIO)
        self._drain()  # bulk chunks still compressing go first: records stay in call order
        t_arr = np.array([t for t, _, _ in buf], np.int64)
        order = np.argsort(t_arr, kind="stable")  # the message index by log time (records in call order)
        self._bulk_emit(cid, t_arr[order], np.frombuffer(raw, np.uint8), offsets[order], comp_name, data)

    def _flush_all_frames(self) -> None:
        for cid in list(self._frame_bufs):
            self._flush_frames(cid)

    def write_labels(self, topic: str, labels: Labels, *, kind: str = "",
                     metadata: Mapping[str, str] | None = None) -> None:
        """A label track as state changes (``ctxlog.Label``), names kept on the channel too.

        With ``labels.confidence`` each message carries its ``confidence`` (NaN: left out), and the
        channel gets a ``ctxlog.Label`` schema record that declares the field (other channels
        keep the original schema bytes)."""
        meta = {"names": json.dumps({str(k): v for k, v in sorted(labels.names.items())}),
                "kind": kind, **(metadata or {})}
        if labels.confidence is None:
            self.channel_id(topic, LABEL_SCHEMA, meta)
            for t, i in zip(labels.t_ns.tolist(), labels.ids.tolist(), strict=True):
                self.add_message(topic, t, encode_label(t, i, labels.names.get(i, "")))
            return
        if topic not in self._channels:
            key = LABEL_SCHEMA + "+confidence"
            if key not in self._schemas:
                sid = self.writer.register_schema(LABEL_SCHEMA, SchemaEncoding.Protobuf,
                                                  file_descriptor_set_bytes(label_confidence=True))
                self._schemas[key] = sid
                self._schema_records[sid] = Schema(id=sid, name=LABEL_SCHEMA, encoding=SchemaEncoding.Protobuf,
                                                   data=file_descriptor_set_bytes(label_confidence=True))
            self.register_channel(topic, MessageEncoding.Protobuf, self._schemas[key],
                                  {str(k): str(v) for k, v in meta.items()})
        for t, i, c in zip(labels.t_ns.tolist(), labels.ids.tolist(), labels.confidence.tolist(), strict=True):
            self.add_message(topic, t, encode_label(t, i, labels.names.get(i, ""), c))

    def write_events(self, topic: str, events: Iterable[tuple[int, int, Mapping[str, Any]]],
                     metadata: Mapping[str, str] | None = None) -> None:
        """``foxglove.Event`` spans: (start_ns, end_ns inclusive, key/values)."""
        self.channel_id(topic, EVENT_SCHEMA, metadata)
        for start, end, kv in events:
            ev = Event(metadata=[KeyValuePair(key=str(k), value=str(v)) for k, v in kv.items()])
            ev.start_time.FromNanoseconds(int(start))
            ev.end_time.FromNanoseconds(int(end))
            self.add_message(topic, start, ev.SerializeToString())

    def write_logs(self, topic: str, entries: Iterable[tuple[int, str, str, str]],
                   metadata: Mapping[str, str] | None = None) -> None:
        """``foxglove.Log`` entries: (t_ns, level name, message, source name)."""
        self.channel_id(topic, LOG_SCHEMA, metadata)
        for t, level, message, name in entries:
            lg = Log(level=LOG_LEVELS[level.upper()], message=message, name=name)  # type: ignore[arg-type]
            lg.timestamp.FromNanoseconds(int(t))
            self.add_message(topic, t, lg.SerializeToString())

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """A metadata record; non-string values are stored as JSON."""
        self.writer.add_metadata(name, {str(k): v if isinstance(v, str) else json.dumps(v)
                                        for k, v in data.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int = 0) -> None:
        self.writer.add_attachment(time.time_ns(), int(log_time), name, media_type, data)
