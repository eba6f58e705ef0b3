"""What kinlog ships (``kinlog.resources``): the repository's folders are the source of truth,
read through the package; a pipeline is named by path or by a shipped name."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

from kinlog import resources
from kinlog.errors import InputError, ParameterError

REPO = Path(__file__).resolve().parents[1]


def test_package_data_are_the_repository_folders() -> None:
    for name in ("pipelines", "recordings", "schemas"):
        link = REPO / "kinlog" / "data" / name
        if not link.is_symlink():
            pytest.skip(f"{link} is not a symbolic link on this checkout (git core.symlinks=false)")
        assert link.resolve() == (REPO / name).resolve()
    assert resources.demo_recording().resolve() == (REPO / "recordings" / "demo" / "raw.mcap").resolve()
    assert resources.schema_file().read_bytes() == (REPO / "schemas" / "kinlog.proto").read_bytes()


def test_shipped_pipelines_with_their_descriptions() -> None:
    found = {p.name: p for p in resources.shipped_pipelines()}
    files = sorted(p.stem for p in (REPO / "pipelines").glob("*.toml"))
    assert sorted(found) == files and {"default", "paper"} <= set(found)
    for name, sp in found.items():
        head = tomllib.loads((REPO / "pipelines" / f"{name}.toml").read_text())["pipeline"]
        assert sp.description == head["description"]
        assert sp.path.read_bytes() == (REPO / "pipelines" / f"{name}.toml").read_bytes()


def test_a_path_wins_over_a_name(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    shipped = resources.pipeline_path("default")
    assert shipped.read_bytes() == (REPO / "pipelines" / "default.toml").read_bytes()
    assert resources.pipeline_path("paper.toml").name == "paper.toml"
    Path("default").write_text('[pipeline]\nname = "mine"\n')
    assert resources.pipeline_path("default") == Path("default")  # the file here, not the shipped one
    assert resources.shipped_pipeline("default") == shipped  # the demo's: always the shipped one
    os.mkdir("ntu")  # a session folder named like a pipeline: `kinlog run ntu ntu/`
    assert resources.pipeline_path("ntu").read_bytes() == (REPO / "pipelines" / "ntu.toml").read_bytes()
    os.mkdir("sessions")
    with pytest.raises(ParameterError, match=r"sessions: is not a pipeline file \(a folder\?\)"):
        resources.pipeline_path("sessions")


def test_unknown_name_lists_the_shipped_ones(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterError, match=r"^defualt: no such pipeline file, nor a shipped pipeline of that name "
                                             r"\(shipped: default, ntu, paper; `kinlog pipelines` describes them\)$"):
        resources.pipeline_path("defualt")
    with pytest.raises(ParameterError, match="no such pipeline file"):
        resources.pipeline_path("sub/default")  # a path that does not exist is not a name


def test_nothing_shipped_says_reinstall(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(resources, "_roots", lambda: [tmp_path])
    assert resources.shipped_pipelines() == []
    with pytest.raises(ParameterError, match="ships no pipelines .*reinstall kinlog"):
        resources.pipeline_path("default")
    with pytest.raises(ParameterError, match="'default' is not shipped .*reinstall kinlog"):
        resources.shipped_pipeline("default")
    with pytest.raises(InputError, match="schema kinlog.proto not found .*reinstall kinlog"):
        resources.schema_file()


def test_broken_links_fall_back_to_the_checkout(tmp_path, monkeypatch) -> None:
    # a checkout without symbolic links: kinlog/data/pipelines is a small text file
    (tmp_path / "pipelines").write_text("../../pipelines")
    monkeypatch.setattr(resources, "_roots", lambda: [tmp_path, REPO])
    assert resources.pipeline_path("paper").resolve() == (REPO / "pipelines" / "paper.toml").resolve()
