"""Pipeline TOML validation: everything is checked before any work, errors name section.key."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Literal

import pytest

from kinlog.errors import ParameterError
from kinlog.pipeline.config import load_pipeline, params_json
from tests.pipeline.fakes import CLASSES, FakeParams, Inner

REPO = Path(__file__).resolve().parents[2]


def _toml(tmp_path: Path, body: str, name: str = "p.toml") -> Path:
    p = tmp_path / name
    p.write_text('[pipeline]\nname = "t"\n' + body)
    return p


def test_maps_tables_onto_dataclasses(tmp_path: Path) -> None:
    p = _toml(tmp_path, "[clean]\nk = 7\npair = [1, 2]\n[clean.inner]\nradius_m = 2\n[fuse]\nmode = 'b'\n")
    pl = load_pipeline(p, classes=CLASSES)
    assert pl.name == "t" and pl.source == str(p)
    assert pl.clean == FakeParams(k=7, pair=(1.0, 2.0), inner=Inner(radius_m=2.0))
    assert isinstance(pl.clean.pair, tuple) and isinstance(pl.clean.inner.radius_m, float)
    assert pl.align == FakeParams()  # a missing table means the defaults
    assert pl.fuse.mode == "b"
    assert pl.report.enabled and pl.report.figures


@pytest.mark.parametrize(("body", "key"), [
    ("[clean]\nkk = 1\n", "clean.kk"),
    ("[clean.inner]\nradius = 1.0\n", "clean.inner.radius"),
    ("[align]\nk = 'four'\n", "align.k"),
    ("[align]\nk = 1.5\n", "align.k"),
    ("[fuse.inner]\non = 1\n", "fuse.inner.on"),
    ("[fuse]\npair = [1, 2, 3]\n", "fuse.pair"),
    ("[fuse]\ninner = 3\n", "fuse.inner"),
    ("[clean]\nk = 0\n", "clean.k"),  # rejected by the dataclass's __post_init__
    ("[align]\nmode = 'c'\n", "align.mode"),
    ("[report]\nfigures = 'yes'\n", "report.figures"),
    ("[report]\ncolour = true\n", "report.colour"),
])
def test_bad_key_or_value_names_section_key_and_file(tmp_path: Path, body: str, key: str) -> None:
    p = _toml(tmp_path, body, "mine.toml")
    with pytest.raises(ParameterError) as exc:
        load_pipeline(p, classes=CLASSES)
    msg = str(exc.value)
    assert key in msg and "mine.toml" in msg, msg


def test_unknown_section_and_header_problems(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match=r"unknown section \[cleaning\]"):
        load_pipeline(_toml(tmp_path, "[cleaning]\nk = 1\n"), classes=CLASSES)
    p = tmp_path / "noname.toml"
    p.write_text("[clean]\nk = 2\n")
    assert load_pipeline(p, classes=CLASSES).name == "noname"  # no [pipeline]: named after the file
    p.write_text("[pipeline]\nname = ''\n[clean]\nk = 2\n")
    with pytest.raises(ParameterError, match="pipeline.name"):
        load_pipeline(p, classes=CLASSES)
    with pytest.raises(ParameterError, match="pipeline.author"):
        load_pipeline(_toml(tmp_path, 'author = "me"\n'), classes=CLASSES)
    p.write_text("[pipeline\nname = 'x'\n")
    with pytest.raises(ParameterError, match="not a valid TOML"):
        load_pipeline(p, classes=CLASSES)
    with pytest.raises(ParameterError, match="not found"):
        load_pipeline(tmp_path / "absent.toml", classes=CLASSES)


def test_params_json_is_canonical() -> None:
    # tuples and lists, and key order, must not make a stage look changed
    assert params_json(FakeParams(pair=(0.0, 1.0))) == params_json(FakeParams())
    assert params_json(FakeParams(k=5)) != params_json(FakeParams())


# --- the real stage parameter classes --------------------------------------------------------


@pytest.mark.parametrize(("body", "key"), [
    ("[clean.kmeans]\nk = -1\n", "clean.kmeans.k"),
    ("[clean.kmeans]\nkay = 3\n", "clean.kmeans.kay"),
    ("[align.rigid]\nrobust = 'cauchy'\n", "align.rigid.robust"),
    ("[align]\nreference = 3\n", "align.reference"),
    ("[fuse]\nmethod = 'median'\n", "fuse.method"),
    ("[fuse.consensus]\nmax_dev_m = -0.1\n", "fuse.consensus.max_dev_m"),
])
def test_real_stage_params_errors_name_the_key(tmp_path: Path, body: str, key: str) -> None:
    with pytest.raises(ParameterError) as exc:
        load_pipeline(_toml(tmp_path, body, "real.toml"))
    assert key in str(exc.value) and "real.toml" in str(exc.value), str(exc.value)


def test_shipped_pipelines_load() -> None:
    from kinlog.stages.align.params import AlignParams
    from kinlog.stages.clean.params import CleanParams
    from kinlog.stages.fuse.params import FuseParams

    paper = load_pipeline(REPO / "pipelines" / "paper.toml")
    assert paper.name == "paper"
    assert paper.clean == CleanParams.paper()  # Algorithm 1 only, nothing beyond the paper
    assert paper.fuse.method == "awf-paper" and paper.fuse == FuseParams.paper()
    # the paper converts into Kinect-3's frame: "auto" picks it on the paper's rig (tests/pipeline/test_rigs.py)
    assert paper.align.reference == "auto"
    default = load_pipeline(REPO / "pipelines" / "default.toml")
    assert default.name == "default" and default.fuse.method == "pairwise-variance"
    # default.toml spells out the stages' defaults; it must not drift from them
    assert default.clean == CleanParams() and default.fuse == FuseParams()
    assert default.align == AlignParams()


@dataclasses.dataclass(frozen=True)
class P:
    limit: float | None = None
    side: Literal["left", "right"] = "left"
    bands: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)


def test_generic_mapping_handles_optional_literal_and_tables() -> None:
    from kinlog.pipeline.config import build_params

    p = build_params(P, {"limit": 2, "side": "right", "bands": {"knee": [0, 1]}}, "x", "f.toml")
    assert p == P(limit=2.0, side="right", bands={"knee": (0.0, 1.0)})
    with pytest.raises(ParameterError, match=r"x\.side must be one of 'left', 'right'"):
        build_params(P, {"side": "up"}, "x", "f.toml")
    with pytest.raises(ParameterError, match=r"x\.limit must be float"):
        build_params(P, {"limit": "far"}, "x", "f.toml")
    with pytest.raises(ParameterError, match=r"x\.bands\.knee must be an array of 2 values"):
        build_params(P, {"bands": {"knee": [1, 2, 3]}}, "x", "f.toml")


def test_the_old_name_of_the_default_fusion_still_loads(tmp_path: Path) -> None:
    """``kinlog`` was the default fusion method's name and its table's: old pipeline files and
    the provenance of old fused files read as ``pairwise-variance`` with the same values."""
    from kinlog.stages.fuse.params import params_from_dict

    old = tmp_path / "old.toml"
    old.write_text('[pipeline]\nname = "old"\n[fuse]\nmethod = "kinlog"\n[fuse.kinlog]\nwindow_frames = 45\n')
    new = tmp_path / "new.toml"
    new.write_text('[pipeline]\nname = "old"\n[fuse]\nmethod = "pairwise-variance"\n'
                   '[fuse.pairwise_variance]\nwindow_frames = 45\n')
    a, b = load_pipeline(old), load_pipeline(new)
    assert a.fuse.method == "pairwise-variance" and a.fuse.pairwise_variance.window_frames == 45
    assert params_json(a.fuse) == params_json(b.fuse)
    recorded = json.loads(params_json(b.fuse))
    recorded["kinlog"] = recorded.pop("pairwise_variance")
    recorded["method"] = "kinlog"  # as an old fused.mcap's provenance spells it
    assert params_from_dict(recorded) == b.fuse
