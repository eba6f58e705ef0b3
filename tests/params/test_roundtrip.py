"""Hypothesis round trips of the parameters: any valid parameters -> provenance JSON or a
pipeline TOML -> the same parameters (and the same canonical JSON); a value outside a
declared range is refused, naming its key and file."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kinlog.params import InvalidParameter, from_table, to_table
from kinlog.params.align import AlignParams
from kinlog.params.clean import CleanParams
from kinlog.params.fuse import FuseParams
from kinlog.pipeline.config import load_pipeline, params_json, pipeline_from_dict
from tests.params.strategies import intervals, outside, to_toml, valid

STAGES = [("clean", CleanParams), ("align", AlignParams), ("fuse", FuseParams)]
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize(("stage", "cls"), STAGES)
@SETTINGS
@given(data=st.data())
def test_provenance_json_round_trip(stage: str, cls: type, data: st.DataObject) -> None:
    p = data.draw(valid(cls))
    stored = json.loads(json.dumps(to_table(p)))  # what provenance keeps: tuples become lists
    back = from_table(cls, stored, stage)
    assert back == p
    assert params_json(back) == params_json(p)


@pytest.mark.parametrize(("stage", "cls"), STAGES)
@SETTINGS
@given(data=st.data())
def test_pipeline_toml_round_trip(stage: str, cls: type, data: st.DataObject) -> None:
    p = data.draw(valid(cls))
    text = to_toml({stage: to_table(p)})
    pl = pipeline_from_dict(tomllib.loads('[pipeline]\nname = "t"\n' + text))
    assert pl.stage_params(stage) == p, text


@pytest.mark.parametrize(("stage", "cls"), STAGES)
@SETTINGS
@given(data=st.data())
def test_a_value_outside_its_range_is_refused_by_key(stage: str, cls: type, data: st.DataObject,
                                                      tmp_path_factory: pytest.TempPathFactory) -> None:
    key, c = data.draw(st.sampled_from(intervals(cls, stage)))
    above = data.draw(st.booleans()) if c.lo is not None and c.hi is not None else c.hi is not None
    bad = outside(c, above)
    table: dict = {}
    inner = table
    parts = key.split(".")
    for part in parts[:-1]:
        inner = inner.setdefault(part, {})
    inner[parts[-1]] = bad
    f = tmp_path_factory.mktemp("p") / "bad.toml"
    f.write_text('[pipeline]\nname = "t"\n' + to_toml(table))
    with pytest.raises(InvalidParameter) as exc:
        load_pipeline(f)
    assert exc.value.key == key and str(exc.value).startswith(f"{f}: {key} = {bad!r}"), str(exc.value)


def test_the_strategies_cover_every_bounded_field() -> None:
    # the refusal test draws from this list: it must hold the stages' ranges, nested ones too
    keys = {k for stage, cls in STAGES for k, _ in intervals(cls, stage)}
    assert {"clean.kmeans.k", "clean.phase.toward_cos", "align.timesync.fine_window_s", "align.rigid.max_iter",
            "fuse.pairwise_variance.cv.half_window", "fuse.consensus.max_dev_m", "clean.unusable_fraction"} <= keys
    assert len(keys) > 80


def test_shipped_pipelines_round_trip_through_toml(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2] / "pipelines"
    for f in sorted(root.glob("*.toml")):
        pl = load_pipeline(f)
        text = to_toml({s: to_table(pl.stage_params(s)) for s in ("clean", "align", "fuse")})
        again = pipeline_from_dict(tomllib.loads(f'[pipeline]\nname = "{pl.name}"\n' + text))
        for s in ("clean", "align", "fuse"):
            assert params_json(again.stage_params(s)) == params_json(pl.stage_params(s)), (f.name, s)
