"""run_clean and ``kinlog clean``: raw.mcap -> clean.mcap (+ clean.rrd), provenance, summary."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import kinlog.cli.clean as cli
from kinlog.errors import ParameterError
from kinlog.io import McapOut, Provenance, Recording, read_skeletons
from kinlog.stages.clean import CleanParams
from kinlog.tasks.clean import run_clean
from kinlog.types import Reason
from tests.conftest import command_app, rerun_cli
from tests.stages.clean.clean_toy import as_raw, walker


def _write_raw(path: Path, seed: int = 0, n: int = 150) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    raws = {}
    for i, yaw in enumerate((0.0, 90.0, -90.0), start=1):
        pos = walker(n, seed=seed + i, yaw_deg=yaw)
        sp = rng.random(pos.shape[:2]) < 0.01
        pos[sp] += 0.4
        raws[f"kinect{i}"] = as_raw(f"kinect{i}", pos)
    with McapOut(path, Provenance("simulate", "sess-123", params={"seed": seed})) as out:
        for r in raws.values():
            out.write_raw(r)
    return raws


def test_run_clean_writes_one_frame_per_raw_frame(tmp_path: Path) -> None:
    raw = tmp_path / "raw.mcap"
    raws = _write_raw(raw)
    out = tmp_path / "clean.mcap"
    rrd = tmp_path / "clean.rrd"
    summary = run_clean(raw, out, CleanParams(), rrd_path=rrd, pipeline="default")
    sk = read_skeletons(out, "clean")
    assert set(sk) == set(raws)
    for s, r in raws.items():
        assert sk[s].n_frames == r.n_frames
        np.testing.assert_array_equal(sk[s].t_ns, r.t_ns)
        assert ((sk[s].reason == Reason.OK) == sk[s].valid).all()
        assert np.isnan(sk[s].positions[~sk[s].valid]).all()
    rec = Recording(out)
    prov = rec.provenance
    assert prov is not None and prov.stage == "clean" and prov.session_id == "sess-123"
    assert prov.pipeline == "default" and prov.params["kmeans"]["k"] == 4
    assert prov.inputs[0]["name"] == "raw.mcap" and prov.inputs[0]["stage"] == "simulate"
    stored = rec.summary_record()["clean"]
    assert stored["sensors"]["kinect1"]["joints"]["KneeLeft"]["reported"] == 150
    assert stored == summary
    assert rrd.exists() and rrd.stat().st_size > 0
    exe = rerun_cli()
    if exe:
        res = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    return command_app(cli)


def test_cli_prints_the_table(app: typer.Typer, tmp_path: Path) -> None:
    raw = tmp_path / "raw.mcap"
    _write_raw(raw, seed=1)
    pipe = tmp_path / "p.toml"
    pipe.write_text('[pipeline]\nname = "mine"\n[clean]\npreset = "paper"\n[clean.kmeans]\nk = 3\n')
    res = CliRunner().invoke(app, ["clean", str(raw), "-o", str(tmp_path / "clean.mcap"), "--pipeline", str(pipe)],
                             env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "kinect1" in res.output and "rejected" in res.output
    prov = Recording(tmp_path / "clean.mcap").provenance
    assert prov is not None and prov.pipeline == "mine"
    assert prov.params["kmeans"]["k"] == 3 and prov.params["velocity"]["enabled"] is False


def test_cli_rejects_unknown_pipeline_key(tmp_path: Path) -> None:
    pipe = tmp_path / "bad.toml"
    pipe.write_text("[clean.kmeans]\nkay = 3\n")
    with pytest.raises(ParameterError, match="kmeans.kay"):
        cli._params(pipe, None)


def test_shipped_pipelines_map_onto_params() -> None:
    import tomllib

    root = Path(__file__).resolve().parents[2] / "pipelines"
    from kinlog.stages.clean.params import params_from_dict

    for name in ("default", "paper"):
        f = root / f"{name}.toml"
        if not f.exists():
            pytest.skip(f"{f} not present")
        params_from_dict(tomllib.loads(f.read_text()).get("clean", {}))  # raises on unknown keys
    paper = params_from_dict(tomllib.loads((root / "paper.toml").read_text())["clean"])
    assert not (paper.velocity.enabled or paper.bone.enabled or paper.leg_swap.enabled or paper.tracking.enabled)


def test_unknown_viz_joint_is_a_parameter_error(tmp_path: Path) -> None:
    raw = tmp_path / "raw.mcap"
    _write_raw(raw, seed=2, n=40)
    # joint names are case-insensitive and any set's spelling works (knee_left, KNEE_LEFT), so a typo it is
    with pytest.raises(ParameterError, match=r"--joint 'KneeLeftt': not a joint of kinect_v2 .*knee_left"):
        run_clean(raw, tmp_path / "clean.mcap", rrd_path=tmp_path / "c.rrd", viz_joint="KneeLeftt")
    assert not (tmp_path / "clean.mcap").exists()


def test_empty_sensor_channel_is_a_warning_not_a_crash(tmp_path: Path) -> None:
    raw = tmp_path / "raw.mcap"
    full = as_raw("kinect1", walker(60, seed=3))
    empty = as_raw("kinect2", walker(60, seed=3)[:0])
    with McapOut(raw, Provenance("simulate", "s-empty")) as out:
        out.write_raw(full)
        out.write_raw(empty)
    rec = Recording(raw)
    if "/kinect/kinect2/body" not in rec.channels:
        pytest.skip("the writer does not create a channel for an empty series")
    summary = run_clean(raw, tmp_path / "clean.mcap")
    assert len(summary["unusable"]["kinect2"]) == 25
    assert set(read_skeletons(tmp_path / "clean.mcap", "clean")) == {"kinect1"}
