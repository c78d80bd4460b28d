"""Copy-through rewriting: a new MCAP with channels added or replaced (MCAP has no append).

Untouched chunks are copied as compressed bytes with their message indexes, never decoded.
A chunk is re-packed message by message only when it holds a dropped channel (or its channel
ids do not line up with the new file's).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode

from .mcapio import iter_record_heads
from .reader import LogReader
from .writer import LogWriter


def _inline_channel_ids(data: bytes, msg_offsets: np.ndarray, msg_lengths: np.ndarray) -> set[int]:
    """Channel ids defined by Channel records inside an uncompressed chunk.

    Message extents come from the message index; only the gaps between them are parsed.
    """
    order = np.argsort(msg_offsets)
    starts = msg_offsets[order]
    ends = starts + 9 + msg_lengths[order]
    gap_starts = np.r_[0, ends]
    gap_ends = np.r_[starts, len(data)]
    ids: set[int] = set()
    for g0, g1 in zip(gap_starts.tolist(), gap_ends.tolist(), strict=True):
        for op, pos, _ in iter_record_heads(data, g0, g1):
            if op == Opcode.CHANNEL:
                ids.add(struct.unpack_from("<H", data, pos + 9)[0])
    return ids


def rewrite(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
            drop: Callable[[str], bool] = lambda topic: False,
            add: Callable[[LogWriter], None] | None = None,
            overwrite: bool = False,
            drop_record: Callable[[str], bool] = lambda name: False,
            window: tuple[int, int] | None = None,
            first: Callable[[LogWriter], None] | None = None) -> dict[str, int]:
    """Write ``dst`` = ``src`` minus channels where ``drop(topic)``, plus what ``add`` writes.

    Attachments and metadata records are kept, except those whose name ``drop_record(name)``
    (so that a re-annotation replaces its own records instead of stacking them). With
    ``window = (start_ns, stop_ns)`` only messages with ``start_ns <= log_time < stop_ns`` are
    kept: chunks wholly inside are still copied raw, chunks wholly outside are skipped, the
    others are re-packed. ``first`` writes before the copied messages (messages that must lead
    in time, e.g. the state at the window start; ``add`` writes after them). Returns counts of chunks copied raw / re-packed / skipped. ``src`` is
    never modified; ``dst`` appears atomically.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        from .errors import LogWriteError

        raise LogWriteError(f"{dst}: output would overwrite the input; choose another path")
    stats = {"chunks_copied": 0, "chunks_repacked": 0, "messages_repacked": 0, "chunks_skipped": 0}
    lo, hi = window if window is not None else (None, None)
    with LogReader(src) as r, LogWriter(dst, overwrite=overwrite) as w:
        s = r.summary
        sid_map = {old: w.register_schema(sc.name, sc.encoding, sc.data)
                   for old, sc in sorted(s.schemas.items())}
        cid_map: dict[int, int] = {}
        for old, ch in sorted(s.channels.items()):
            if drop(ch.topic):
                continue
            cid_map[old] = w.register_channel(ch.topic, ch.message_encoding,
                                              sid_map.get(ch.schema_id, 0), ch.metadata)
        dropped = {cid for cid, ch in s.channels.items() if drop(ch.topic)}
        identity_s = all(k == v for k, v in sid_map.items())
        fh = r.fh
        mw = w.writer
        if first is not None:
            first(w)
        for ci in s.chunk_indexes:
            cids = set(ci.message_index_offsets)
            if lo is not None and hi is not None and (ci.message_end_time < lo or ci.message_start_time >= hi):
                stats["chunks_skipped"] += 1
                continue
            inside = lo is None or hi is None or (ci.message_start_time >= lo and ci.message_end_time < hi)
            same_ids = identity_s and all(cid_map.get(c) == c for c in cids - dropped)
            raw_ok = same_ids and not (cids & dropped) and inside
            idx = {c: r.read_index(ci, c) for c in cids}
            data: bytes | None = None
            if raw_ok and dropped:
                data = r.chunk_data(ci)
                buf = np.frombuffer(data, np.uint8)
                offs = np.concatenate([o for _, o in idx.values()])
                lens = np.ascontiguousarray(buf[offs[:, None] + np.arange(1, 9)]).view("<u8").reshape(-1)
                raw_ok = not (_inline_channel_ids(data, offs, lens.astype(np.int64)) & dropped)
            if raw_ok:
                fh.seek(ci.chunk_start_offset)
                chunk_bytes = fh.read(ci.chunk_length)
                fh.seek(min(ci.message_index_offsets.values()))
                mi_bytes = fh.read(ci.message_index_length)
                w.append_raw_chunk(ci, chunk_bytes, mi_bytes, {c: len(t) for c, (t, _) in idx.items()})
                stats["chunks_copied"] += 1
                continue
            data = data if data is not None else r.chunk_data(ci)
            stats["chunks_repacked"] += 1
            for c in sorted(cids - dropped):
                t, offs = idx[c]
                new_c = cid_map[c]
                if lo is not None:
                    offs = offs[(t >= lo) & (t < hi)]
                for off in offs.tolist():
                    length = struct.unpack_from("<Q", data, off + 1)[0]
                    seq, log_t, pub_t = struct.unpack_from("<IQQ", data, off + 11)
                    mw.add_message(new_c, log_t, data[off + 31:off + 9 + length], pub_t, seq)
                    stats["messages_repacked"] += 1
        for a in r.attachment_records():
            if not drop_record(a.name):
                mw.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in r.metadata_records():
            if not drop_record(m.name):
                mw.add_metadata(m.name, m.metadata)
        # Channels registered above are known to LogWriter too, so `add` can write new ones.
        if add is not None:
            add(w)
    return stats
