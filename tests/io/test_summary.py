"""kinlog.io.summary.parse reads the summary and metadata mcap's reader reads (or leaves the file to it)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from kinlog.io import McapOut, Provenance
from kinlog.io.summary import parse
from kinlog.types import Skeletons

FIELDS = ("statistics", "schemas", "channels", "chunk_indexes", "attachment_indexes", "metadata_indexes")


def _mcap(data: bytes):
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    return summary, {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def _assert_same(data: bytes) -> None:
    got = parse(io.BytesIO(data))
    assert got is not None
    summary, meta = _mcap(data)
    for f in FIELDS:
        assert getattr(got[0], f) == getattr(summary, f), f
    assert got[1] == meta


def _kinlog_file(path, n):
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 33_333_333
    pos = np.random.default_rng(1).normal(size=(n, 25, 3))
    with McapOut(path, Provenance("clean", "s-1", params={"a": [1, 2]})) as out:
        for s in ("kinect1", "kinect2"):
            out.write_skeletons("clean", Skeletons.from_positions(s, t, pos, frame=s))
        out.add_summary("frames", n)
    return path.read_bytes()


def test_a_kinlog_file(tmp_path):
    data = _kinlog_file(tmp_path / "a.mcap", 200)  # 7 one-second chunks per channel, 2 metadata records
    _assert_same(data)
    assert len(parse(io.BytesIO(data))[0].chunk_indexes) == 14


def test_a_file_with_metadata_only(tmp_path):
    with McapOut(tmp_path / "e.mcap", Provenance("clean", "s-1")):
        pass
    _assert_same((tmp_path / "e.mcap").read_bytes())


def test_what_it_does_not_read_is_left_to_mcap():
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD)
    w.start()
    w.add_attachment(create_time=1, log_time=2, name="a.txt", media_type="text/plain", data=b"hi")
    w.finish()
    assert parse(io.BytesIO(buf.getvalue())) is None  # an attachment index
    assert parse(io.BytesIO(buf.getvalue()[:-3])) is None  # no closing magic
    assert parse(io.BytesIO(b"\x89MCAP0\r\n")) is None


@pytest.mark.parametrize("seed", range(4))
def test_a_damaged_summary_parses_as_mcap_parses_it_or_is_left_to_mcap(tmp_path, seed):
    data = _kinlog_file(tmp_path / "a.mcap", 100)
    start = _mcap(data)[0].chunk_indexes[0].chunk_start_offset
    rng = np.random.default_rng(seed)
    summary_start = int.from_bytes(data[-8 - 20:-8 - 12], "little")
    for _ in range(25):
        bad = bytearray(data)
        i = int(rng.integers(summary_start, len(data) - 8 - 29))
        bad[i] ^= 1 << int(rng.integers(8))
        got = parse(io.BytesIO(bytes(bad)))
        try:
            summary, meta = _mcap(bytes(bad))
        except Exception:  # noqa: BLE001 - mcap refuses it: kinlog's parse must leave it to mcap
            summary = None
        if summary is None:
            assert got is None  # what mcap refuses is left to it, and it raises as before
            continue
        if got is None:
            continue  # left to mcap, which answers as before
        assert all(getattr(got[0], f) == getattr(summary, f) for f in FIELDS) and got[1] == meta
    assert start > 0
