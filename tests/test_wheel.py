"""kinlog as a user installs it: build the wheel, check that the package data are real files in
it (the same bytes as the repository's pipelines/, recordings/, schemas/), install it into a
fresh venv (dependencies from PyPI or the local pip cache) and run the shipped demo and a
shipped pipeline by name from a folder outside the repository."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

# every file kinlog reads at run time, as it lies in the repository
SHIPPED = ("pipelines", "recordings", "schemas")


def _repo_files() -> dict[str, bytes]:
    """wheel path -> bytes of every git-tracked file under the shipped folders."""
    r = subprocess.run(["git", "-C", str(REPO), "ls-files", *SHIPPED], capture_output=True, text=True, check=True)
    out = {f"kinlog/data/{p}": (REPO / p).read_bytes() for p in r.stdout.split()}
    # package data kept in kinlog/data itself (not a link to a top-level folder)
    for p in ("marker_map.toml",):
        out[f"kinlog/data/{p}"] = (REPO / "kinlog" / "data" / p).read_bytes()
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(REPO)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = dist.glob("kinlog-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """bin/ of a fresh venv with the wheel installed."""
    env_dir = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--find-links", str(wheel.parent), str(wheel)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return env_dir / "bin"


def test_wheel_holds_the_package_data_as_files(wheel) -> None:
    want = _repo_files()
    assert "kinlog/data/recordings/demo/raw.mcap" in want and "kinlog/data/pipelines/default.toml" in want
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        missing = sorted(set(want) - names)
        assert not missing, missing
        for name, data in want.items():
            info = z.getinfo(name)
            assert (info.external_attr >> 28) != 0o12, f"{name} is a symbolic link in the wheel"
            assert hashlib.sha256(z.read(name)).hexdigest() == hashlib.sha256(data).hexdigest(), name
        # nothing else under kinlog/data (no stray outputs of a checkout)
        assert {n for n in names if n.startswith("kinlog/data/")} == set(want)


def test_installed_kinlog_runs_the_demo_and_a_pipeline_by_name(installed, tmp_path) -> None:
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(RERUN_ANALYTICS="false", COLUMNS="200")
    kinlog = str(installed / "kinlog")

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([kinlog, *args], cwd=outside, env=env, capture_output=True, text=True)

    where = subprocess.run([str(installed / "python"), "-c", "import kinlog, sys; print(kinlog.__file__)"],
                           cwd=outside, env=env, capture_output=True, text=True, check=True).stdout.strip()
    assert not Path(where).resolve().is_relative_to(REPO), where  # the wheel's copy, not the checkout

    r = run("pipelines")
    assert r.returncode == 0, r.stderr
    assert all(name in r.stdout for name in ("default", "paper", "ntu")) and str(REPO) not in r.stdout

    r = run("demo", "--out", "D")
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads((outside / "D" / "report.json").read_text())
    assert report["session"]["pipeline"] == "default" and report["session"]["reference"] == "kinect3"
    assert (outside / "D" / "raw.mcap").read_bytes() == (REPO / "recordings" / "demo" / "raw.mcap").read_bytes()

    d2 = outside / "D2"
    d2.mkdir()
    (d2 / "raw.mcap").write_bytes((outside / "D" / "raw.mcap").read_bytes())
    r = run("run", "default", "D2/")
    assert r.returncode == 0, r.stderr[-3000:]
    # 3 clean steps, align, fuse, 5 baseline steps, report
    assert "11 ran, 0 skipped" in r.stdout and "reference sensor: kinect3" in r.stdout
    # the same pipeline on the same recording: the same fused result as the demo's
    assert (d2 / "report.json").exists()
    a = json.loads((d2 / "report.json").read_text())["methods"]["kinlog"]["joint_rmse_m"]
    assert a == report["methods"]["kinlog"]["joint_rmse_m"]

    r = run("run", "no-such-pipeline", "D2/")
    assert r.returncode == 1 and r.stderr.startswith("error: no-such-pipeline: no such pipeline file")
    assert "shipped: default, ntu, paper" in r.stderr
