"""Provenance metadata, atomic writes, and protection of raw recordings."""

from __future__ import annotations

import pytest

from kinlog.errors import OutputError
from kinlog.io import McapOut, Provenance, Recording, input_record, sha256_file
from kinlog.io.atomic import atomic_write_text
from tests.conftest import make_raw


def _write_raw(path, rng, session="s1"):
    with McapOut(path, Provenance("simulate", session, params={"seed": 3})) as out:
        out.write_raw(make_raw("kinect1", 10, rng))


def test_provenance_recorded(tmp_path, rng):
    raw = tmp_path / "raw.mcap"
    _write_raw(raw, rng)
    out_path = tmp_path / "clean.mcap"
    sk = make_raw("kinect1", 5, rng)
    with McapOut(out_path, Provenance("clean", "s1", params={"k": 3, "nested": {"a": 1.5}},
                                      pipeline="paper", inputs=(input_record(raw, "simulate"),))) as out:
        out.write_raw(sk)
        out.add_summary("kinect1", {"rejected": 4})
    rec = Recording(out_path)
    prov = rec.provenance
    assert prov is not None
    assert prov.stage == "clean" and prov.session_id == "s1" and prov.pipeline == "paper"
    assert prov.params == {"k": 3, "nested": {"a": 1.5}}
    assert prov.inputs[0]["sha256"] == sha256_file(raw) and prov.inputs[0]["name"] == "raw.mcap"
    assert prov.kinlog_version
    assert rec.summary_record() == {"kinect1": {"rejected": 4}}


def test_crash_leaves_no_file_and_keeps_old(tmp_path, rng):
    target = tmp_path / "clean.mcap"
    with pytest.raises(RuntimeError), McapOut(target, Provenance("clean", "s")) as out:
        out.write_raw(make_raw("kinect1", 5, rng))
        raise RuntimeError("boom")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []
    # an existing stage output survives a failed rewrite byte for byte
    with McapOut(target, Provenance("clean", "s")) as out:
        out.write_raw(make_raw("kinect1", 5, rng))
    before = target.read_bytes()
    with pytest.raises(RuntimeError), McapOut(target, Provenance("clean", "s")) as out:
        out.write_raw(make_raw("kinect1", 7, rng))
        raise RuntimeError("boom")
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clean.mcap"]


def test_raw_recording_never_overwritten(tmp_path, rng):
    raw = tmp_path / "raw.mcap"
    _write_raw(raw, rng)
    before = raw.read_bytes()
    with pytest.raises(OutputError, match="raw.mcap"):
        McapOut(raw, Provenance("clean", "s1"))
    with pytest.raises(OutputError, match="raw.mcap"):
        McapOut(raw, Provenance("simulate", "s2"))
    with pytest.raises(OutputError, match="own input"):
        McapOut(raw, Provenance("clean", "s1", inputs=(input_record(raw),)))
    assert raw.read_bytes() == before


def test_atomic_text_refuses_overwrite_when_asked(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "one")
    with pytest.raises(OutputError):
        atomic_write_text(p, "two", overwrite=False)
    assert p.read_text() == "one"
    atomic_write_text(p, "three")
    assert p.read_text() == "three"
