"""Fuse task and CLI: aligned.mcap -> fused.mcap (+ fused.rrd), provenance, errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinlog.errors import ParameterError
from kinlog.io import McapOut, Provenance, Recording, read_fused, read_weights
from kinlog.stages.fuse import FuseParams, fuse
from kinlog.tasks.fuse import run_fuse
from kinlog.testing.aligned import default_mix, synth_session


@pytest.fixture
def aligned_mcap(tmp_path: Path) -> tuple[Path, dict]:
    ss = synth_session(default_mix(3), n_frames=60, seed=1)
    path = tmp_path / "aligned.mcap"
    with McapOut(path, Provenance("align", "session-xyz")) as out:
        for sk in ss.aligned.values():
            out.write_skeletons("aligned", sk)
    return path, ss.aligned


def test_run_fuse_roundtrip(tmp_path: Path, aligned_mcap: tuple[Path, dict]) -> None:
    path, aligned = aligned_mcap
    out = tmp_path / "fused.mcap"
    rrd = tmp_path / "fused.rrd"
    summary = run_fuse(path, out, FuseParams(), rrd_path=rrd, pipeline="default")
    direct = fuse(aligned, FuseParams())
    sk, method, n = read_fused(out)
    w = read_weights(out)
    assert method == "pairwise-variance" and sk.frame == "kinect3"
    np.testing.assert_array_equal(sk.valid, direct.fused.valid)
    np.testing.assert_allclose(sk.positions[sk.valid], direct.fused.positions[direct.fused.valid])
    np.testing.assert_array_equal(n, direct.n_sensors)
    np.testing.assert_allclose(w.weights, direct.weights.weights)
    assert w.sensors == tuple(aligned)
    rec = Recording(out)
    assert rec.provenance.session_id == "session-xyz" and rec.provenance.stage == "fuse"
    assert rec.provenance.params["method"] == "pairwise-variance" and rec.provenance.pipeline == "default"
    assert rec.summary_record()["fuse"]["coverage"] == pytest.approx(summary["coverage"])
    assert rrd.stat().st_size > 1000


@pytest.mark.slow
def test_cli_fuse(tmp_path: Path, aligned_mcap: tuple[Path, dict]) -> None:
    path, _ = aligned_mcap
    out = tmp_path / "fused.mcap"
    toml = tmp_path / "p.toml"
    toml.write_text('[pipeline]\nname = "t"\n[fuse]\nmethod = "average"\n')
    cmd = [sys.executable, "-m", "kinlog.cli", "fuse", str(path), "-o", str(out), "--pipeline", str(toml)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert read_fused(out)[1] == "average"
    r = subprocess.run([*cmd[:-2], "--method", "single", "--sensor", "kinect9"], capture_output=True, text=True,
                       check=False)
    assert r.returncode == 1 and "error:" in r.stderr and "kinect9" in r.stderr
    toml.write_text('[fuse]\nmethd = "average"\n')
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert r.returncode == 1 and "fuse.methd" in r.stderr


def test_run_fuse_rejects_bad_params(aligned_mcap: tuple[Path, dict], tmp_path: Path) -> None:
    with pytest.raises(ParameterError):
        run_fuse(aligned_mcap[0], tmp_path / "f.mcap", FuseParams(method="single", sensor="nope"))
    assert not (tmp_path / "f.mcap").exists()
