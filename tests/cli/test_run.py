"""``kinlog run`` / ``kinlog batch`` through the CLI entry point (fake tasks, real pipelines)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.pipeline.cli import run_main
from tests.pipeline.fakes import TASKS, make_session

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def fake_tasks(monkeypatch):
    monkeypatch.setattr("kinlog.pipeline.runner.default_tasks", lambda: dict(TASKS))


_kinlog = run_main


def test_run_then_rerun_says_skipped(tmp_path, monkeypatch, capsys, fake_tasks) -> None:
    # paper.toml: clean, align, fuse, the three baselines (via clean.initial, align.initial), report
    s = make_session(tmp_path / "s", seed=1)
    code, out, _ = _kinlog(monkeypatch, capsys, "run", str(REPO / "pipelines" / "paper.toml"), str(s))
    assert code == 0 and "9 ran, 0 skipped" in out
    assert json.loads((s / "clean.mcap").exists() and (s / "run.json").read_text())["pipeline"] == "paper"
    code, out, _ = _kinlog(monkeypatch, capsys, "run", str(REPO / "pipelines" / "paper.toml"), str(s))
    assert code == 0 and "0 ran, 9 skipped" in out and "inputs and parameters unchanged" in out
    code, out, _ = _kinlog(monkeypatch, capsys, "run", str(REPO / "pipelines" / "paper.toml"), str(s), "--force")
    assert code == 0 and "9 ran, 0 skipped" in out and "forced" in out


def test_bad_pipeline_is_one_error_line(tmp_path, monkeypatch, capsys, fake_tasks) -> None:
    s = make_session(tmp_path / "s", seed=1)
    bad = tmp_path / "bad.toml"
    bad.write_text('[pipeline]\nname = "x"\n[clean.kmeans]\nkay = 3\n')
    code, out, err = _kinlog(monkeypatch, capsys, "run", str(bad), str(s))
    assert code == 1 and err.startswith("error: ") and "clean.kmeans.kay" in err and "bad.toml" in err
    assert not (s / "clean.mcap").exists()  # validated before any work


def test_batch_reports_failures_and_exits_1(tmp_path, monkeypatch, capsys, fake_tasks) -> None:
    for i in range(3):
        make_session(tmp_path / f"s{i}", seed=i)
    (tmp_path / "s1" / "FAIL").touch()
    code, out, _ = _kinlog(monkeypatch, capsys, "batch", str(REPO / "pipelines" / "default.toml"), str(tmp_path),
                           "--workers", "1")
    assert code == 1
    assert "2/3 sessions ok" in out and "failed s1: StageError" in out.replace("\n", " ")
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert doc["n_failed"] == 1 and doc["pipeline"] == "default"


def test_shipped_pipelines_by_name_and_reference_override(tmp_path, monkeypatch, capsys, fake_tasks) -> None:
    from kinlog.io import Recording

    s = make_session(tmp_path / "s", seed=1)
    monkeypatch.chdir(tmp_path)
    code, out, err = _kinlog(monkeypatch, capsys, "run", "paper", str(s), "--reference", "cam9")
    assert code == 0, err
    prov = Recording(s / "aligned.mcap").provenance
    assert prov.pipeline == "paper" and prov.params["reference"] == "cam9"
    for i in range(2):
        make_session(tmp_path / "arch" / f"s{i}", seed=i)
    code, out, err = _kinlog(monkeypatch, capsys, "batch", "default", str(tmp_path / "arch"), "--workers", "1",
                             "--reference", "left_pc")
    assert code == 0, err
    for i in range(2):
        prov = Recording(tmp_path / "arch" / f"s{i}" / "aligned.mcap").provenance
        assert prov.pipeline == "default" and prov.params["reference"] == "left_pc"
    code, _out, err = _kinlog(monkeypatch, capsys, "batch", "papr", str(tmp_path / "arch"))
    assert code == 1 and err == ("error: papr: no such pipeline file, nor a shipped pipeline of that name "
                                 "(shipped: default, ntu, paper; `kinlog pipelines` describes them)\n")
    code, _out, err = _kinlog(monkeypatch, capsys, "run", "default", str(s), "--reference", " ")
    assert code == 1 and err == "error: --reference: give a sensor name or auto\n"


def test_pipelines_command_lists_names_and_descriptions(monkeypatch, capsys) -> None:
    import tomllib

    monkeypatch.setenv("COLUMNS", "400")
    code, out, _err = _kinlog(monkeypatch, capsys, "pipelines")
    assert code == 0
    for f in (REPO / "pipelines").glob("*.toml"):
        desc = tomllib.loads(f.read_text())["pipeline"]["description"]
        assert f.stem in out and desc in " ".join(out.split()), f


@pytest.mark.parametrize("jobs", ["0", "-1", "two", "1.5"])
def test_bad_jobs_is_one_error_line(tmp_path, monkeypatch, capsys, fake_tasks, jobs) -> None:
    s = make_session(tmp_path / "s", seed=1)
    code, _out, err = _kinlog(monkeypatch, capsys, "run", "paper", str(s), "--jobs", jobs)
    assert code == 1 and err.startswith("error: --jobs: give a number of steps at a time") and repr(jobs) in err
    assert sorted(p.name for p in s.iterdir()) == ["raw.mcap"]


@pytest.mark.parametrize("jobs", ["1", "2", "auto"])
def test_jobs_run_the_same_steps(tmp_path, monkeypatch, capsys, fake_tasks, jobs) -> None:
    s = make_session(tmp_path / "s", seed=1)
    code, out, _ = _kinlog(monkeypatch, capsys, "run", "paper", str(s), "--jobs", jobs)
    assert code == 0 and "9 ran, 0 skipped" in out
    steps = [st["stage"] for st in json.loads((s / "run.json").read_text())["last_run"]["stages"]]
    assert steps == ["clean", "align", "fuse", "clean.initial", "align.initial", "fuse.awf", "fuse.ro-af",
                     "fuse.ro-awf", "report"]
