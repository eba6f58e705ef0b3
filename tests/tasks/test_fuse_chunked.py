"""The fuse task in time chunks: fused.mcap (body, weights, Foxglove scene) and fused.rrd of a
chunked run equal a whole-session run's; the reads are bounded by the chunk; a short session is
one chunk (the whole-session path); bad chunk_s is refused."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinlog.errors import ParameterError, StageError
from kinlog.io import McapOut, Provenance, Recording, read_fused, read_weights
from kinlog.stages.fuse import FuseParams
from kinlog.stages.fuse.params import params_from_dict
from kinlog.tasks import fuse as task
from kinlog.testing.aligned import default_mix, synth_session

SECONDS, CHUNK_S = 45.0, 10.0


@pytest.fixture(scope="module")
def aligned_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ss = synth_session(default_mix(4), n_frames=int(SECONDS * 30), seed=2)
    path = tmp_path_factory.mktemp("chunked") / "aligned.mcap"
    with McapOut(path, Provenance("align", "session-chunks")) as out:
        for sk in ss.aligned.values():
            out.write_skeletons("aligned", sk)
    return path


@pytest.mark.parametrize("method", ["pairwise-variance", "awf-paper"])
def test_chunked_files_equal_whole(tmp_path: Path, aligned_mcap: Path, method: str) -> None:
    p = FuseParams.paper() if method == "awf-paper" else FuseParams()
    whole = task.run_fuse(aligned_mcap, tmp_path / "w.mcap", replace(p, chunk_s=0.0), rrd_path=tmp_path / "w.rrd")
    parts = task.run_fuse(aligned_mcap, tmp_path / "c.mcap", replace(p, chunk_s=CHUNK_S), rrd_path=tmp_path / "c.rrd")
    assert parts["chunks"] == 4 and "chunks" not in whole
    (fw, mw, nw), (fc, mc, nc) = read_fused(tmp_path / "w.mcap"), read_fused(tmp_path / "c.mcap")
    assert mw == mc == method
    np.testing.assert_array_equal(fc.t_ns, fw.t_ns)
    np.testing.assert_array_equal(fc.valid, fw.valid)
    np.testing.assert_array_equal(fc.state, fw.state)
    np.testing.assert_array_equal(nc, nw)
    assert np.max(np.abs(fc.positions - fw.positions)[fw.valid]) <= 1e-9
    ww, wc = read_weights(tmp_path / "w.mcap"), read_weights(tmp_path / "c.mcap")
    np.testing.assert_allclose(wc.weights, ww.weights, rtol=0, atol=1e-9)
    for key in ("n_frames", "missing_joint_frames", "floored", "cross_view", "used_joint_frames", "foxglove"):
        assert parts[key] == whole[key], key
    assert parts["coverage"] == pytest.approx(whole["coverage"], abs=1e-12)
    cw, cc = Recording(tmp_path / "w.mcap").channels, Recording(tmp_path / "c.mcap").channels
    assert {t: c.count for t, c in cc.items()} == {t: c.count for t, c in cw.items()}
    assert cc["/foxglove/scene"].count == fw.n_frames
    assert Recording(tmp_path / "c.mcap").summary_record()["fuse"]["chunks"] == 4
    assert (tmp_path / "c.rrd").stat().st_size > 0.5 * (tmp_path / "w.rrd").stat().st_size


def test_reads_are_bounded_by_the_chunk(tmp_path: Path, aligned_mcap: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    frames: list[int] = []
    real = task.read_skeletons

    def counting(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        out = real(*args, **kwargs)
        frames.append(next(iter(out.values())).n_frames)
        return out

    monkeypatch.setattr(task, "read_skeletons", counting)
    p = replace(FuseParams(), chunk_s=CHUNK_S)
    task.run_fuse(aligned_mcap, tmp_path / "c.mcap", p, rrd_path=tmp_path / "c.rrd")
    lead, trail = 642, 10  # the default's overlap in frames (tests/stages/fuse/test_fuse_chunked.py)
    bound = int(CHUNK_S * 1.5 * 30) + int((lead + trail + 4) * 1.05) + 2  # the longest core: 1.5 chunks
    assert len(frames) == 4 and max(frames) <= bound < SECONDS * 30
    # without chunks: one read of every frame
    frames.clear()
    task.run_fuse(aligned_mcap, tmp_path / "w.mcap", replace(p, chunk_s=0.0))
    assert frames == [int(SECONDS * 30)]


def test_short_session_is_one_chunk(tmp_path: Path, aligned_mcap: Path) -> None:
    s = task.run_fuse(aligned_mcap, tmp_path / "f.mcap", replace(FuseParams(), chunk_s=SECONDS + 1))
    assert "chunks" not in s and s["n_frames"] == int(SECONDS * 30)


def test_bad_chunk_s_is_refused() -> None:
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ParameterError, match="chunk_s"):
            params_from_dict({"chunk_s": bad})


def test_an_error_in_a_later_chunk_keeps_the_old_output(tmp_path: Path, aligned_mcap: Path) -> None:
    # kinect1 leaves the common timeline after 30 s: chunk 0 is fused and written to the
    # temporary, chunk 3 fails; the fused.mcap already there stays as it was, no temporary left
    ss = synth_session(default_mix(3), n_frames=int(SECONDS * 30), seed=3)
    bad = dict(ss.aligned)
    t = bad["kinect1"].t_ns.copy()
    t[int(30 * 30):] += 1
    bad["kinect1"] = bad["kinect1"].with_(t_ns=t)
    src = tmp_path / "aligned.mcap"
    with McapOut(src, Provenance("align", "s")) as out:
        for sk in bad.values():
            out.write_skeletons("aligned", sk)
    fused = tmp_path / "fused.mcap"
    task.run_fuse(aligned_mcap, fused, replace(FuseParams(), chunk_s=CHUNK_S))
    old = fused.read_bytes()
    with pytest.raises(StageError, match="kinect1"):
        task.run_fuse(src, fused, replace(FuseParams(), chunk_s=CHUNK_S), rrd_path=tmp_path / "fused.rrd")
    assert fused.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["aligned.mcap", "fused.mcap"]
