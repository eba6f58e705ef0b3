"""kinlog.io.mcap_bulk writes the bytes mcap's pure-Python Writer writes, and McapOut through it
writes the files the old McapOut (mcap's Writer, one add_message per message) wrote."""

from __future__ import annotations

import io
import itertools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from kinlog.errors import OutputError
from kinlog.io import McapOut, Provenance, codec, integrity
from kinlog.io import writer as writer_mod
from kinlog.io.mcap_bulk import BulkWriter, time_cuts
from kinlog.types import FusionWeights, Skeletons

T0 = 1_700_000_000_000_000_000


class _McapRef(McapWriter):
    """mcap's Writer as McapOut used it, with add_messages as its loop of add_message."""

    def __init__(self, stream, chunk_size=1 << 20):
        super().__init__(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)

    def add_messages(self, channel_id, log_times, datas, flush_before=()):
        for i, (t, d) in enumerate(zip(log_times, datas, strict=True)):
            if i in flush_before:
                self.flush()
            self.add_message(channel_id=channel_id, log_time=int(t), data=d, publish_time=int(t))


def _script(w, rng):
    """A call sequence with the cases McapOut meets: several schemas and channels (some registered
    while a chunk is open), a channel with no message, metadata between chunks and with a chunk
    open, chunks closed by size (small chunk_size) and by flush, times out of order."""
    w.start(profile="", library="kinlog/test")
    s1 = w.register_schema(name="a.A", encoding="protobuf", data=b"schema-a" * 10)
    c1 = w.register_channel(topic="/a", message_encoding="protobuf", schema_id=s1)
    w.flush()  # no message yet: the schema and channel records wait for the first chunk
    w.add_messages(c1, T0 + np.arange(40) * 33_333_333, [rng.bytes(int(k)) for k in rng.integers(0, 300, 40)])
    s2 = w.register_schema(name="b.B", encoding="protobuf", data=b"schema-b")  # into the open chunk
    c2 = w.register_channel(topic="/b", message_encoding="protobuf", schema_id=s2, metadata={"k": "v"})
    w.add_metadata("early", {"x": "1", "yy": "22"})  # the open chunk stays open
    w.flush()
    w.register_channel(topic="/empty", message_encoding="protobuf", schema_id=s2)
    times = T0 + rng.permutation(500).astype(np.int64) * 1_000_000  # out of order
    datas = [rng.bytes(int(k)) for k in rng.integers(50, 400, 500)]
    for a, b in ((0, 1), (1, 180), (180, 180), (180, 500)):  # blocks of any size, one empty
        w.add_messages(c2, times[a:b], datas[a:b])
    w.flush()
    w.add_messages(c1, T0 + np.arange(100) * 10, [rng.bytes(int(k)) for k in rng.integers(0, 90, 100)],
                   flush_before=[0, 5, 5, 60, 99])
    w.add_messages(c1, [T0 - 5], [b""])
    w.add_metadata("kinlog.provenance", {"stage": "test"})
    w.finish()


@pytest.mark.parametrize("chunk_size", [1 << 20, 2000, 1])
def test_bulk_writer_writes_mcaps_bytes(chunk_size):
    ref, new = io.BytesIO(), io.BytesIO()
    _script(_McapRef(ref, chunk_size), np.random.default_rng(5))
    _script(BulkWriter(new, chunk_size), np.random.default_rng(5))
    assert new.getvalue() == ref.getvalue()
    if chunk_size == 2000:  # the case has chunks closed by size: 500 messages of ~225 bytes
        summary = make_reader(io.BytesIO(new.getvalue())).get_summary()
        assert len(summary.chunk_indexes) > 40


def test_bulk_file_reads_back_with_crcs():
    buf = io.BytesIO()
    _script(BulkWriter(buf, 2000), np.random.default_rng(6))
    reader = make_reader(io.BytesIO(buf.getvalue()), validate_crcs=True)
    msgs = list(reader.iter_messages(log_time_order=False))
    assert len(msgs) == 641
    assert sorted(ch.topic for ch in reader.get_summary().channels.values()) == ["/a", "/b", "/empty"]
    stats = reader.get_summary().statistics
    assert (stats.message_count, stats.message_start_time) == (641, T0 - 5)
    assert stats.message_end_time == T0 + 39 * 33_333_333  # /a's last; /b ends at T0 + 0.499 s
    assert [m.name for m in reader.iter_metadata()] == ["early", "kinlog.provenance"]


def _old_time_cuts(t, t0, span):
    cuts = []
    for i, ti in enumerate(t.tolist()):
        if ti - t0 >= span:
            cuts.append(i)
            t0 = ti
    return cuts, t0


def test_time_cuts_are_the_old_loops():
    rng = np.random.default_rng(7)
    for t in (np.arange(0, 10_000, 7), np.sort(rng.integers(0, 10_000, 300)), rng.integers(0, 10_000, 300),
              np.array([5, 5, 5, 2000, 2000]), np.zeros(0, np.int64)):
        for t0 in (0, 3, -5000, 20_000):
            assert time_cuts(t, t0, 1000) == _old_time_cuts(t, t0, 1000)
    assert time_cuts(np.array([0, 999, 1000, 1999, 2000]), 0, 1000) == ([2, 4], 2000)


def test_negative_log_time_is_refused():
    w = BulkWriter(io.BytesIO())
    w.start()
    with pytest.raises(OutputError, match="non-negative"):
        w.add_messages(1, np.array([-1]), [b"x"])


# -- McapOut: the new path against the old one ------------------------------------------------

def _old_write(self, topic, items, msg_type=None):
    """McapOut.write as it was (one add_message per message), kept as the reference."""
    if topic != self._typed:
        self._handoff.refuse(topic)
    it = iter(items)
    head = next(it, None)
    if head is None:
        return
    first = head[1]
    if msg_type is None:
        msg_type = codec.PB_BY_KIND[codec.topic_kind(topic)[0]] if isinstance(first, bytes) else type(first)
    cid = self._channel(topic, msg_type)
    writer = self._writer
    writer.flush()
    chunk_t0 = head[0]
    for t, m in itertools.chain((head,), it):
        if t - chunk_t0 >= writer_mod.CHUNK_NS:
            writer.flush()
            chunk_t0 = t
        data = m if isinstance(m, bytes) else m.SerializeToString(deterministic=True)
        writer.add_message(channel_id=cid, log_time=t, data=data, publish_time=t)


def _session_file(path: Path, n: int) -> None:
    rng = np.random.default_rng(3)
    t = T0 + np.arange(n, dtype=np.int64) * 33_333_333
    pos = rng.normal(0.0, 1.0, size=(n, 25, 3))
    pos[rng.random((n, 25)) < 0.1] = np.nan
    sk = Skeletons.from_positions("kinect1", t, pos, frame="kinect1")
    sk2 = Skeletons.from_positions("kinect2", t[::2], pos[::2], frame="kinect1")
    w = FusionWeights(sensors=("kinect1", "kinect2"), t_ns=t, weights=rng.random((n, 2, 25)),
                      variances=rng.random((n, 2, 25)))
    with McapOut(path, Provenance("fuse", "session-1", params={"k": 1})) as out:
        out.write_skeletons("aligned", sk)
        out.write("/aligned/empty", [])
        out.write_skeletons("aligned", sk2)
        out.write_weights(w)
        out.add_summary("frames", n)


@pytest.mark.parametrize("chunk_bytes", [1 << 20, 5000])
def test_mcapout_writes_the_old_paths_bytes(tmp_path, monkeypatch, chunk_bytes):
    monkeypatch.setattr(writer_mod, "CHUNK_BYTES", chunk_bytes)  # 5000: chunks closed by size too
    _session_file(tmp_path / "new.mcap", 700)
    monkeypatch.setattr(writer_mod, "BulkWriter", _McapRef)
    monkeypatch.setattr(writer_mod.McapOut, "write", _old_write)
    _session_file(tmp_path / "old.mcap", 700)
    new = (tmp_path / "new.mcap").read_bytes()
    assert new == (tmp_path / "old.mcap").read_bytes()
    reader = make_reader(io.BytesIO(new), validate_crcs=True)
    n_chunks = len(reader.get_summary().chunk_indexes)
    if chunk_bytes > 1e5:  # 1 s chunks: 31 frames of 33.3 ms (30 frames span 0.99999999 s), 16 at 66.7 ms
        assert n_chunks == 23 + 22 + 23  # 700 frames of kinect1 and of the weights, 350 of kinect2
    else:
        assert n_chunks > 100
    times = [m.log_time for _, ch, m in reader.iter_messages(topics=["/aligned/kinect2/body"], log_time_order=False)]
    assert times == (T0 + np.arange(0, 700, 2) * 33_333_333).tolist()


def _rerun() -> Path | None:
    exe = Path(sys.executable).parent / "rerun"
    return exe if exe.exists() else None


@pytest.mark.skipif(_rerun() is None, reason="no rerun CLI next to the interpreter")
def test_rerun_mcap_check_accepts_the_file_and_catches_a_flipped_byte(tmp_path):
    _session_file(tmp_path / "s.mcap", 200)
    res = subprocess.run([str(_rerun()), "mcap", "check", str(tmp_path / "s.mcap")], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "RERUN_ANALYTICS": "false"})
    assert res.returncode == 0, res.stderr
    rows = [ln for ln in res.stdout.splitlines() if ln.split()[:1] in (["ok"], ["warn"], ["error"])]
    assert len(rows) == 3 and all(r.startswith("ok") for r in rows)
    data = bytearray((tmp_path / "s.mcap").read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside a chunk's compressed data
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    res = subprocess.run([str(_rerun()), "mcap", "check", str(tmp_path / "bad.mcap")], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "RERUN_ANALYTICS": "false"})
    assert res.returncode != 0


def test_recover_of_a_cut_bulk_file_keeps_every_whole_chunk(tmp_path):
    from kinlog.adapters.recover import recover

    _session_file(tmp_path / "s.mcap", 300)
    data = (tmp_path / "s.mcap").read_bytes()
    reader = make_reader(io.BytesIO(data))
    full = {}
    for _, ch, m in reader.iter_messages(log_time_order=False):
        full.setdefault(ch.topic, []).append(m.log_time)
    chunks = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = chunks[len(chunks) // 2].chunk_start_offset + 40  # inside a chunk: it and what follows are lost
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    s = recover(tmp_path / "cut.mcap", tmp_path / "fixed.mcap")
    assert not s["complete"]
    kept = chunks[:len(chunks) // 2]
    got = {}
    with open(tmp_path / "fixed.mcap", "rb") as fh:
        for _, ch, m in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=False):
            got.setdefault(ch.topic, []).append(m.log_time)
    assert sum(len(v) for v in got.values()) == s["messages"] > 0
    for topic, times in got.items():  # each topic keeps its first messages, in order
        assert times == full[topic][:len(times)]
    with open(tmp_path / "s.mcap", "rb") as fh:  # every message of the chunks before the cut, none after
        assert s["messages"] == sum(len(integrity._read_chunk(fh, ci)) for ci in kept)
