"""The decoded-series cache (kinlog/io/cache.py, seeded by McapOut through kinlog/io/handoff.py):
a run decodes each chunk at most once, what the cache gives equals a fresh read, a file changed
on disk is read again, the byte bound holds, and what is shared is read-only."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from kinlog.io import (
    McapOut,
    Provenance,
    integrity,
    read_calibrations,
    read_fused,
    read_raw,
    read_skeletons,
    read_truth,
)
from kinlog.io.cache import CACHE, SeriesCache, active
from kinlog.io.reader import read_weights
from kinlog.types import Skeletons
from tests.pipeline.sessions import simulated_session


def _decodes(path: Path) -> dict[int, int]:
    """chunk offset -> times decoded, of one file."""
    key = str(path.resolve())
    return {off: n for (f, off), n in integrity.CHUNK_READS.items() if f == key}


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    from kinlog.pipeline.config import load_pipeline
    from kinlog.pipeline.runner import run_session

    s = simulated_session(tmp_path_factory.mktemp("cache") / "S", seed=5, seconds=8.0)
    integrity.CHUNK_READS.clear()
    run_session(load_pipeline(Path(__file__).resolve().parents[2] / "pipelines" / "default.toml"), s, rrd=False)
    return s


@pytest.mark.slow
def test_a_default_run_decodes_each_chunk_at_most_once(session) -> None:
    files = sorted(session.glob("*.mcap"))
    assert len(files) >= 10  # raw, the two-pass clean, align, fuse and the paper's baselines
    counts = {p.name: _decodes(p) for p in files}
    assert max(n for c in counts.values() for n in c.values()) == 1, counts
    assert len(counts["raw.mcap"]) > 0  # the archive is read (once)
    # what a stage wrote is handed to the next without reading it: no skeleton chunk is decoded
    for name in ("clean.pass1.mcap", "clean.mcap", "clean.initial.mcap", "fused.mcap", "fused.ro-af.mcap"):
        assert counts[name] == {}, name


def _same(a, b, where: str = "") -> None:
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and a != a:
        assert isinstance(b, float) and b != b, where  # NaN
    else:
        assert a == b, where


def _all_reads(path: Path) -> dict[str, object]:
    from kinlog.io import Recording

    rec = Recording(path)
    out: dict[str, object] = {}
    for prefix in ("clean", "aligned"):
        if rec.sensors(prefix):
            out[prefix] = read_skeletons(path, prefix)
    if rec.sensors("body"):
        out["raw"] = read_raw(path)
    if rec.sensors("calibration"):
        out["calibrations"] = read_calibrations(path)
    if "/fused/body" in rec.channels:
        out["fused"] = read_fused(path)
        out["weights"] = read_weights(path)
    out["truth"] = read_truth(path)
    return out


@pytest.mark.slow
def test_cached_values_equal_a_fresh_read(session) -> None:
    from kinlog.pipeline.config import load_pipeline
    from kinlog.pipeline.runner import run_steps

    pipeline = load_pipeline(Path(__file__).resolve().parents[2] / "pipelines" / "default.toml")
    fresh = {p.name: _all_reads(p) for p in sorted(session.glob("*.mcap"))}  # no run: read from the files
    with active():
        run_steps(pipeline, session, rrd=False, force=True)  # the cache now holds what the run handed over
        assert len(CACHE) > 0
        cached = {}
        for path in sorted(session.glob("*.mcap")):
            hits = CACHE.hits
            cached[path.name] = _all_reads(path)
            assert CACHE.hits > hits, path.name  # served by the cache
        CACHE.clear()
        for path in sorted(session.glob("*.mcap")):
            _same(cached[path.name], _all_reads(path), path.name)  # a fresh decode of the file gives the same
    for name, values in fresh.items():  # and the same as outside a run (arrays of the reader's own)
        _same(values, cached[name], name)


def _skeletons(n: int, rng) -> Skeletons:
    """A random clean series of kinect1: n frames ~33 ms apart (one-second chunks)."""
    pos = rng.normal(0.0, 0.5, size=(n, 25, 3)) + np.array([0.0, 0.0, 2.5])
    valid = rng.random((n, 25)) > 0.1
    pos[~valid] = np.nan
    return Skeletons(sensor="kinect1", t_ns=(10**9 + np.arange(n) * 33_333_333).astype(np.int64), positions=pos,
                     valid=valid, reason=np.where(valid, 0, 1).astype(np.uint8),
                     state=rng.integers(0, 3, (n, 25)).astype(np.uint8), correction=np.zeros(n, np.uint8),
                     body_id=np.full(n, 7, np.uint64), frame="kinect1")


def _write(path: Path, sk) -> None:
    with McapOut(path, Provenance("clean", "s1")) as out:
        out.write_skeletons("clean", sk)


def test_a_handed_over_series_is_read_without_the_file_and_is_read_only(tmp_path, rng) -> None:
    sk = _skeletons(90, rng)
    p = tmp_path / "clean.mcap"
    with active():
        _write(p, sk)
        got = read_skeletons(p, "clean")["kinect1"]
        assert _decodes(p) == {}
        assert np.array_equal(got.positions, sk.positions, equal_nan=True) and got.positions is not sk.positions
        with pytest.raises(ValueError, match="read-only"):
            got.positions[0, 0, 0] = 1.0
        sk.positions[0, 0, 0] = 7.0  # the writer's arrays stay the caller's: the cache holds a copy
        assert read_skeletons(p, "clean")["kinect1"].positions[0, 0, 0] != 7.0
    assert len(CACHE) == 0  # emptied when the run ends
    mine = read_skeletons(p, "clean")["kinect1"]  # outside a run: decoded from the file, the reader's own arrays
    assert _decodes(p) and mine.positions.flags.writeable


def test_outside_a_run_nothing_is_kept(tmp_path, rng) -> None:
    p = tmp_path / "clean.mcap"
    _write(p, _skeletons(30, rng))
    read_skeletons(p, "clean")
    read_skeletons(p, "clean")
    assert len(CACHE) == 0 and set(_decodes(p).values()) == {2}


@pytest.fixture
def run_cache():
    with active():
        yield CACHE


def test_a_file_changed_on_disk_is_read_again(tmp_path, rng, run_cache) -> None:
    p = tmp_path / "clean.mcap"
    first, second = _skeletons(60, rng), _skeletons(60, rng)
    _write(p, first)
    assert np.array_equal(read_skeletons(p, "clean")["kinect1"].positions, first.positions, equal_nan=True)
    _write(p, second)  # replaced by an atomic rename: a new inode
    assert np.array_equal(read_skeletons(p, "clean")["kinect1"].positions, second.positions, equal_nan=True)
    # rewritten in place (same inode, same size) with other bytes and a later mtime: read from the file
    data = (tmp_path / "first.mcap")
    _write(data, first)
    st = p.stat()
    p.write_bytes(data.read_bytes())
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    integrity.CHUNK_READS.clear()
    assert np.array_equal(read_skeletons(p, "clean")["kinect1"].positions, first.positions, equal_nan=True)
    assert sum(_decodes(p).values()) > 0


def test_the_byte_bound_holds_and_the_least_recent_goes_first() -> None:
    c = SeriesCache(limit=3600)
    c.enabled = True
    key = ("/x", 1, 1, 1)
    c.put(key, "a", np.zeros(100))  # 800 bytes each; at most 900 (a quarter) per entry
    c.put(key, "b", np.zeros(100))
    c.put(key, "c", np.zeros(100))
    assert c.get(key, "a") is not None  # a is now the most recent
    c.put(key, "d", np.zeros(100))
    c.put(key, "e", np.zeros(100))  # 5 x 800 > 3600: the least recent (b) goes
    assert c.bytes <= c.limit and c.get(key, "b") is None and c.get(key, "a") is not None
    big = c.put(key, "f", np.zeros(200))  # 1600 bytes > 900: returned, not kept
    assert c.get(key, "f") is None and not big.flags.writeable
    c.put(("/x", 2, 2, 2), "a", np.zeros(10))  # a new version of the same path drops the old one's
    assert c.get(key, "a") is None and len(c) == 1


def test_a_series_larger_than_the_bound_is_read_from_the_file_each_time(tmp_path, rng, monkeypatch,
                                                                       run_cache) -> None:
    sk = _skeletons(60, rng)
    monkeypatch.setattr(CACHE, "limit", 1000)  # far below one series: nothing is kept or handed over
    p = tmp_path / "clean.mcap"
    _write(p, sk)
    integrity.CHUNK_READS.clear()
    a = read_skeletons(p, "clean")["kinect1"]
    b = read_skeletons(p, "clean")["kinect1"]
    assert len(CACHE) == 0 and set(_decodes(p).values()) == {2}
    assert np.array_equal(a.positions, b.positions, equal_nan=True)


def test_a_time_window_bypasses_the_cache_unless_it_holds_the_whole_file(tmp_path, rng, run_cache) -> None:
    sk = _skeletons(90, rng)
    p = tmp_path / "clean.mcap"
    _write(p, sk)
    t = sk.t_ns
    integrity.CHUNK_READS.clear()
    part = read_skeletons(p, "clean", window=(int(t[10]), int(t[50])))["kinect1"]
    assert part.n_frames == 40 and sum(_decodes(p).values()) > 0 and part.positions.flags.writeable
    integrity.CHUNK_READS.clear()
    whole = read_skeletons(p, "clean", window=(int(t[0]), int(t[-1]) + 1))["kinect1"]
    assert whole.n_frames == 90 and _decodes(p) == {}  # one chunk's window of a short session


def test_a_series_written_chunk_by_chunk_is_handed_over_whole(tmp_path, rng, run_cache) -> None:
    sk = _skeletons(90, rng)
    p = tmp_path / "clean.mcap"
    with McapOut(p, Provenance("clean", "s1")) as out:
        for r in (slice(0, 30), slice(30, 31), slice(31, 90)):  # as a chunked stage writes its cores
            out.write_skeletons("clean", sk.with_(t_ns=sk.t_ns[r], positions=sk.positions[r], valid=sk.valid[r],
                                                  reason=sk.reason[r], state=sk.state[r],
                                                  correction=sk.correction[r], body_id=sk.body_id[r]))
    handed = read_skeletons(p, "clean")["kinect1"]
    assert _decodes(p) == {}
    CACHE.clear()
    _same(handed, read_skeletons(p, "clean")["kinect1"], "chunked")
    assert sum(_decodes(p).values()) > 0


def test_a_topic_larger_than_an_entry_is_not_copied_while_writing(tmp_path, rng, run_cache, monkeypatch) -> None:
    from kinlog.io.cache import nbytes
    from kinlog.io.handoff import Handoff

    sk = _skeletons(60, rng)
    monkeypatch.setattr(CACHE, "limit", 3 * nbytes(sk))  # the file's budget holds it, one entry (a quarter) not
    h = Handoff()
    h.add("/clean/kinect1/body", "skeletons", sk)
    assert h.pieces == {} and h.size == 0  # refused at once, nothing held


def test_nbytes_and_freeze_reach_every_array_of_a_series():
    from kinlog.io.cache import freeze, nbytes
    from kinlog.types import Skeletons

    t = np.arange(10, dtype=np.int64)
    sk = Skeletons.from_positions("kinect1", t, np.zeros((10, 25, 3)), frame="kinect1")
    arrays = [getattr(sk, f.name) for f in dataclasses.fields(sk) if isinstance(getattr(sk, f.name), np.ndarray)]
    assert len(arrays) == 7  # t_ns, positions, valid, reason, state, correction, body_id
    assert nbytes({"a": [sk, (sk, "x")], "n": 3}) == 2 * sum(a.nbytes for a in arrays)
    freeze(sk)
    assert not any(a.flags.writeable for a in arrays)
