"""CRC checks on every read, physically impossible positions refused, recover of a file cut
anywhere, and the output guard shared by every writer."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from kinlog.adapters.recover import recover
from kinlog.errors import InputError, OutputError
from kinlog.io import McapOut, Provenance, Recording, read_raw, read_skeletons
from kinlog.io.atomic import atomic_path, atomic_write_text
from kinlog.io.writer import CHUNK_NS
from kinlog.types import Skeletons
from tests.conftest import make_raw


def _raw_file(path, rng, n=90):
    """Two sensors of n frames (~33 ms apart: ~3 s, so ~3 one-second chunks each)."""
    with McapOut(path, Provenance("simulate", "s1")) as out:
        out.write_raw(make_raw("kinect1", n, rng))
        out.write_raw(make_raw("kinect2", n, rng))
    return path


def _chunks(path):
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    return s, sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _flip(path, offset):
    b = bytearray(path.read_bytes())
    b[offset] ^= 0x5A
    path.write_bytes(bytes(b))


def test_flip_in_a_chunk_names_file_channel_and_time_range(tmp_path, rng):
    p = _raw_file(tmp_path / "raw.mcap", rng)
    summary, chunks = _chunks(p)
    k2 = next(c for c in summary.channels.values() if c.topic == "/kinect/kinect2/body").id
    ci = [c for c in chunks if k2 in c.message_index_offsets][1]  # kinect2's second second
    _flip(p, ci.chunk_start_offset + ci.chunk_length // 2)
    with pytest.raises(InputError) as e:
        Recording(p)
    msg = str(e.value)
    t0 = summary.statistics.message_start_time
    assert str(p) in msg and "/kinect/kinect2/body" in msg and "/kinect/kinect1/body" not in msg
    assert f"from {(ci.message_start_time - t0) / 1e9:.3f} s to {(ci.message_end_time - t0) / 1e9:.3f} s" in msg
    assert "kinlog recover" in msg and "\n" not in msg


def test_chunk_crc_checked_when_the_file_has_no_data_crc(tmp_path, rng):
    """A file another writer made without a data-section CRC: the chunk's own CRC catches it on read."""
    from mcap_protobuf.schema import register_schema

    from kinlog.io import codec
    from kinlog.schemas import kinlog_pb2 as pb

    raw = make_raw("kinect1", 40, rng)
    p = tmp_path / "foreign.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh, chunk_size=2048)  # mcap's defaults: chunk CRCs, no data CRC
        w.start()
        cid = w.register_channel(codec.raw_topic("kinect1"), "protobuf", register_schema(w, pb.BodyFrame))
        for t, data in codec.encode_raw(raw):
            w.add_message(cid, t, data, t)
        w.finish()
    good = read_raw(p)["kinect1"]
    assert np.array_equal(good.positions, raw.positions, equal_nan=True)
    _, chunks = _chunks(p)
    ci = chunks[len(chunks) // 2]
    # a flip in the compressed payload (after the chunk's 8-byte times, sizes, CRC and compression name)
    _flip(p, ci.chunk_start_offset + ci.chunk_length - 20)
    Recording(p)  # opening reads only the summary
    with pytest.raises(InputError, match=r"corrupt chunk .*/kinect/kinect1/body from"):
        read_raw(p)


def test_summary_and_metadata_damage_are_errors(tmp_path, rng):
    p = _raw_file(tmp_path / "raw.mcap", rng)
    data = p.read_bytes()
    with open(p, "rb") as fh:
        fh.seek(len(data) - 8 - 29 + 1 + 8)
        summary_start = int.from_bytes(fh.read(8), "little")
    q = tmp_path / "q.mcap"
    q.write_bytes(data)
    _flip(q, summary_start + 30)
    with pytest.raises(InputError, match="summary section CRC"):
        Recording(q)
    # the provenance metadata record lies outside every chunk
    q.write_bytes(data)
    _flip(q, data.index(b"session_id") + 3)
    with pytest.raises(InputError, match="outside the message chunks"):
        Recording(q)


@pytest.mark.parametrize("seed", range(3))
def test_every_single_byte_flip_is_caught(tmp_path, seed):
    """Seeded flips at 60 offsets across the whole file: every one is an error, none reads."""
    rng = np.random.default_rng(seed)
    p = _raw_file(tmp_path / "raw.mcap", rng, n=40)
    data = p.read_bytes()
    for off in rng.choice(len(data), 60, replace=False).tolist():
        q = tmp_path / "f.mcap"
        b = bytearray(data)
        b[off] ^= int(rng.integers(1, 256))
        q.write_bytes(bytes(b))
        with pytest.raises(InputError):
            read_raw(q)


def test_impossible_positions_refused_at_decode(tmp_path, rng):
    raw = make_raw("kinect1", 10, rng)
    raw.positions[4, 0, 7] = [0.1, 25.0, 2.0]  # 25 m up: no Kinect reports that
    with McapOut(tmp_path / "far.mcap", Provenance("simulate", "s")) as out:
        out.write_raw(raw)
    with pytest.raises(InputError, match=r"kinect1/body frame 4 .*physically possible"):
        read_raw(tmp_path / "far.mcap")
    raw.positions[4, 0, 7] = [np.inf, 0.0, 2.0]
    with McapOut(tmp_path / "inf.mcap", Provenance("simulate", "s")) as out:
        out.write_raw(raw)
    with pytest.raises(InputError, match="frame 4"):
        read_raw(tmp_path / "inf.mcap")
    # a valid joint must have a finite position; an invalid one may be NaN
    pos = rng.normal(size=(5, 25, 3))
    sk = Skeletons.from_positions("kinect1", np.arange(5, dtype=np.int64), pos, "kinect1")
    sk.positions[2, 3] = np.nan  # still flagged valid
    with McapOut(tmp_path / "clean.mcap", Provenance("clean", "s")) as out:
        out.write_skeletons("clean", sk)
    with pytest.raises(InputError, match="frame 2"):
        read_skeletons(tmp_path / "clean.mcap", "clean")
    sk.valid[2, 3] = False
    with McapOut(tmp_path / "clean2.mcap", Provenance("clean", "s")) as out:
        out.write_skeletons("clean", sk)
    assert np.isnan(read_skeletons(tmp_path / "clean2.mcap", "clean")["kinect1"].positions[2, 3]).all()


@pytest.mark.parametrize("fraction", [0.15, 0.4, 0.5, 0.75, 0.95])
def test_recover_of_a_cut_file_keeps_every_complete_chunk(tmp_path, rng, fraction):
    """Cut anywhere: recover gets back exactly the messages of the chunks before the cut, so
    at most one chunk (<= 1 s of one channel) of what lay before the cut is lost."""
    p = _raw_file(tmp_path / "raw.mcap", rng, n=150)
    summary, chunks = _chunks(p)
    assert all(c.message_end_time - c.message_start_time < CHUNK_NS for c in chunks)
    assert all(len(c.message_index_offsets) == 1 for c in chunks)  # one channel per chunk
    data = p.read_bytes()
    cut = int(len(data) * fraction)
    cutp = tmp_path / "cut.mcap"
    cutp.write_bytes(data[:cut])
    with open(p, "rb") as fh:
        every = [(ch.topic, m.log_time) for _s, ch, m in make_reader(fh).iter_messages(log_time_order=False)]
    complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
    crossing = [c for c in chunks if c.chunk_start_offset < cut < c.chunk_start_offset + c.chunk_length]
    expect = sum(c.message_index_offsets and _count(p, c) for c in complete)
    s = recover(cutp, tmp_path / "fixed.mcap")
    assert s["messages"] == expect
    lost_before_cut = sum(_count(p, c) for c in crossing)
    assert lost_before_cut <= 31  # one chunk: at most 1 s of one 30 Hz channel
    with open(tmp_path / "fixed.mcap", "rb") as fh:
        got = [(ch.topic, m.log_time) for _s, ch, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert got == every[: len(got)]  # a prefix of the original, in storage order
    assert summary.statistics.message_count == len(every)


def _count(path, ci):
    """Messages in one chunk, from the message index records that follow it (so a damaged
    payload can still be counted): opcode, length, channel id (2 bytes), entries' byte length
    (4 bytes), then 16 bytes per message."""
    with open(path, "rb") as fh:
        fh.seek(ci.chunk_start_offset + ci.chunk_length)
        data = fh.read(ci.message_index_length)
    n, o = 0, 0
    while o < len(data):
        length = int.from_bytes(data[o + 1:o + 9], "little")
        n += int.from_bytes(data[o + 11:o + 15], "little") // 16
        o += 9 + length
    return n


# --- the output guard ------------------------------------------------------------------------


def test_no_writer_replaces_a_raw_recording_or_another_stages_output(tmp_path, rng):
    raw = _raw_file(tmp_path / "S2" / "raw.mcap", rng)
    sk = Skeletons.from_positions("kinect1", np.arange(3, dtype=np.int64), np.zeros((3, 25, 3)), "kinect1")
    with McapOut(tmp_path / "S2" / "clean.mcap", Provenance("clean", "s1")) as out:
        out.write_skeletons("clean", sk)
    before = {p.name: p.read_bytes() for p in (tmp_path / "S2").iterdir()}
    for target in ("raw.mcap", "clean.mcap"):
        # an export, a report, an .rrd: anything not the stage
        with pytest.raises(OutputError, match=target), atomic_path(tmp_path / "S2" / target) as tmp:
            tmp.write_text("csv")
        with pytest.raises(OutputError, match=target):
            atomic_write_text(tmp_path / "S2" / target, "x")
    with (pytest.raises(OutputError, match="output of `clean`.*align may not replace it"),  # whatever its name
          McapOut(tmp_path / "S2" / "clean.mcap", Provenance("align", "s1")) as out):
        pass
    assert {p.name: p.read_bytes() for p in (tmp_path / "S2").iterdir() if not p.name.startswith(".")} == before
    with McapOut(tmp_path / "S2" / "clean.mcap", Provenance("clean", "s1")) as out:  # a stage re-makes its own
        out.write_skeletons("clean", sk)
    assert raw.read_bytes() == before["raw.mcap"]


def test_export_refuses_a_raw_recording_as_target(tmp_path, rng):
    from kinlog.adapters.export import export

    _raw_file(tmp_path / "S3" / "raw.mcap", rng)
    raw2 = _raw_file(tmp_path / "S2" / "raw.mcap", rng)
    before = raw2.read_bytes()
    with pytest.raises(OutputError, match="raw recording"):
        export(tmp_path / "S3" / "raw.mcap", raw2, "csv", ["raw"])
    assert raw2.read_bytes() == before


def test_unwritable_target_is_one_output_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where a folder should be")
    with pytest.raises(OutputError, match="cannot create its folder"):
        atomic_write_text(blocker / "out" / "x.txt", "x")
    with pytest.raises(OutputError, match="folder"):
        atomic_write_text(tmp_path, "x")


def test_stale_temporaries_removed_live_ones_kept(tmp_path):
    import os
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    (tmp_path / f".clean.mcap.tmp-{dead_pid}").write_bytes(b"half")
    (tmp_path / f".kinlog.rbl.tmp-{dead_pid}.rbl").write_bytes(b"half")
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (tmp_path / f".fused.mcap.tmp-{live.pid}").write_bytes(b"being written")
        atomic_write_text(tmp_path / "note.txt", "x")
        names = sorted(p.name for p in tmp_path.iterdir())
        assert names == [f".fused.mcap.tmp-{live.pid}", "note.txt"]
        assert os.getpid() != dead_pid
    finally:
        live.kill()
        live.wait()


def test_recover_skips_a_damaged_chunk_and_keeps_the_rest(tmp_path, rng):
    p = _raw_file(tmp_path / "raw.mcap", rng, n=150)
    summary, chunks = _chunks(p)
    bad = chunks[3]
    _flip(p, bad.chunk_start_offset + bad.chunk_length - 30)
    with pytest.raises(InputError, match="kinlog recover"):
        read_raw(p)
    s = recover(p, tmp_path / "fixed.mcap")
    assert len(s["damaged_chunks"]) == 1
    assert s["messages"] == summary.statistics.message_count - _count(p, bad)
    got = read_raw(tmp_path / "fixed.mcap")
    assert sum(r.n_frames for r in got.values()) == s["messages"]
