"""The one loader: TOML tables -> parameter dataclasses, keys named in errors, key and value
aliases, presets defined once (the CLI's --preset reads the same table)."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from kinlog.errors import ParameterError
from kinlog.params import Interval, InvalidParameter, OneOf, Params, from_table, param, to_table
from kinlog.params.align import AlignParams
from kinlog.params.clean import CleanParams, KMeansParams, RegionParams
from kinlog.params.fuse import FuseParams
from kinlog.pipeline.config import load_pipeline


@dataclass(frozen=True)
class Weighted(Params):
    """A nested table that was renamed: ``[t.old_name]`` is its old key."""

    _section = "t.weighted"

    window: int = param(300, Interval(int, 2, None))


@dataclass(frozen=True)
class Top(Params):
    _section = "t"

    method: str = param("weighted", OneOf("weighted", "average"), value_aliases={"old_name": "weighted"})
    weighted: Weighted = param(factory=Weighted, aliases=("old_name",))
    scale: float = 1.0
    pair: tuple[float, float] = (0.0, 1.0)


def test_tables_map_onto_nested_dataclasses_with_toml_types_converted() -> None:
    p = from_table(Top, {"scale": 2, "pair": [1, 2], "weighted": {"window": 30}}, "t")
    assert p == Top(scale=2.0, pair=(1.0, 2.0), weighted=Weighted(window=30))
    assert type(p.scale) is float and type(p.pair) is tuple and type(p.pair[0]) is float


def test_old_key_and_old_value_of_a_renamed_method_still_load() -> None:
    # an old file: method = "old_name" and its table [t.old_name]
    old = from_table(Top, tomllib.loads('method = "old_name"\n[old_name]\nwindow = 60\n'), "t")
    assert old == Top(method="weighted", weighted=Weighted(window=60))
    assert to_table(old) == {"method": "weighted", "weighted": {"window": 60}, "scale": 1.0, "pair": (0.0, 1.0)}
    with pytest.raises(InvalidParameter) as exc:  # both spellings at once is ambiguous
        from_table(Top, {"weighted": {"window": 5}, "old_name": {"window": 6}}, "t", source="f.toml")
    assert exc.value.key == "t.old_name" and "given twice" in str(exc.value) and "f.toml" in str(exc.value)
    with pytest.raises(InvalidParameter) as exc:  # the alias's own keys are checked like the field's
        from_table(Top, {"old_name": {"window": 1}}, "t")
    assert exc.value.key == "t.old_name.window"


@pytest.mark.parametrize(("table", "key", "words"), [
    ({"scale": "big"}, "t.scale", "must be a number, got string 'big'"),
    ({"pair": [1, 2, 3]}, "t.pair", "must be an array of 2 values"),
    ({"pair": [1, "x"]}, "t.pair[1]", "must be a number"),
    ({"weighted": 3}, "t.weighted", "must be a table"),
    ({"weighted": {"windw": 3}}, "t.weighted.windw", "unknown key (known in [t.weighted]: window)"),
    ({"weighted": {"window": 1}}, "t.weighted.window", "must be an integer >= 2"),
    ({"method": "median"}, "t.method", "must be one of 'weighted', 'average'"),
])
def test_errors_carry_the_dotted_key_and_the_file(table: dict, key: str, words: str) -> None:
    with pytest.raises(InvalidParameter) as exc:
        from_table(Top, table, "t", source="my.toml")
    assert exc.value.key == key and words in str(exc.value) and str(exc.value).startswith("my.toml: " + key)


def test_a_constraint_error_is_named_where_the_table_was_read() -> None:
    # Weighted's own section is t.weighted; read at another place, the error names that place
    with pytest.raises(InvalidParameter) as exc:
        from_table(Weighted, {"window": 0}, "elsewhere.w")
    assert exc.value.key == "elsewhere.w.window"


def test_presets_are_one_table_used_by_the_loader_and_the_cli() -> None:
    from kinlog.cli import clean as cli_clean

    presets = CleanParams.presets()
    assert list(presets) == ["default", "paper", "passthrough"]
    for name, make in presets.items():
        assert from_table(CleanParams, {"preset": name}, "clean") == make()
        assert cli_clean._params(None, name)[0] == make()
    # the --preset help lists exactly the table's names
    opt = next(p for p in cli_clean.clean.__defaults__ if getattr(p, "param_decls", None) == ("--preset",))
    assert opt.help == "default | paper | passthrough"
    with pytest.raises(ParameterError, match="--preset: unknown preset 'papr'"):
        cli_clean._params(None, "papr")
    assert CleanParams.paper() != CleanParams() and CleanParams.passthrough().unusable is False


def test_preset_then_overrides_keep_the_presets_other_values() -> None:
    p = from_table(CleanParams, {"preset": "paper", "region": {"horizontal_radius_m": 2}}, "clean")
    assert p.region == RegionParams(structure=False, horizontal_radius_m=2.0)  # paper's structure=False kept
    assert p.phase.enabled is False and p.kmeans == KMeansParams()
    with pytest.raises(InvalidParameter) as exc:
        from_table(CleanParams, {"preset": "fast"}, "clean", source="x.toml")
    assert exc.value.key == "clean.preset" and "default, paper, passthrough" in str(exc.value)
    assert from_table(FuseParams, {"preset": "paper"}, "fuse") == FuseParams.paper()


def test_fuse_method_names_come_from_a_callable(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    import kinlog.params.fuse as fuse_params

    # before the method registry is loaded the light list answers (the registry's own test
    # registers a method and loads a pipeline naming it)
    monkeypatch.delitem(sys.modules, "kinlog.stages.fuse.registry", raising=False)
    with pytest.raises(InvalidParameter, match="fuse.method"):
        FuseParams(method="mine")
    monkeypatch.setattr(fuse_params, "METHOD_NAMES", (*fuse_params.METHOD_NAMES, "mine"))
    assert FuseParams(method="mine").method == "mine"  # asked when the value is checked


@pytest.mark.parametrize(("body", "key"), [
    ("[clean.region.bands]\nknee = [0.5, 0.1]\n", "clean.region.bands.knee"),
    ("[clean.region.bands]\nelbw = [0.1, 0.5]\n", "clean.region.bands.elbw"),
    ("[clean.kmeans]\nk_range = [2, 30]\n", "clean.kmeans.k_range"),
    ("[clean.subject]\ndepth_m = [3.0, 1.0]\n", "clean.subject.depth_m"),
    ("[align.timesync]\nedge_guard_s = 0.3\n", "align.timesync.edge_guard_s"),
    ("[align.timesync]\nmax_offset_s = 20\n", "align.timesync.max_offset_s"),
    ("[align.rigid]\nmin_pairs = 500\nmax_pairs = 400\n", "align.rigid.max_pairs"),
    ("[fuse.pairwise_variance]\ncentered = true\nsmooth_frames = 8\n", "fuse.pairwise_variance.smooth_frames"),
    ("[fuse.pairwise_variance.cv]\nhalf_window = 31\n", "fuse.pairwise_variance.cv.half_window"),
    ("[fuse]\npreset = 'fast'\n", "fuse.preset"),
    ("[report]\nenabled = 1\n", "report.enabled"),
])
def test_pipeline_file_errors_name_file_and_key(tmp_path: Path, body: str, key: str) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('[pipeline]\nname = "t"\n' + body)
    with pytest.raises(InvalidParameter) as exc:
        load_pipeline(f)
    assert exc.value.key == key and exc.value.source == str(f), str(exc.value)
    assert str(exc.value).startswith(f"{f}: {key}")


def test_defaults_of_every_stage_validate_and_are_equal_to_a_reload() -> None:
    for cls, path in ((CleanParams, "clean"), (AlignParams, "align"), (FuseParams, "fuse")):
        d = cls()
        assert from_table(cls, to_table(d), path) == d
        assert from_table(cls, {}, path) == d
        assert dataclasses.replace(d) == d
