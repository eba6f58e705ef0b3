"""The fusion-method registry: a method registered from this file (a per-joint median) is
picked up by batch fuse, streaming fuse, leave-one-out, ``kinlog fuse --method`` and the pipeline
validation, with values against a hand computation; a method without a streaming form and
unknown names are refused clearly."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import kinlog.stages.fuse as fuse_stage
from kinlog.errors import ParameterError
from kinlog.io import McapOut, Provenance, read_fused
from kinlog.stages.fuse import (
    FuseParams,
    StreamingFuser,
    fuse,
    fuse_leave_one_out,
    registry,
)
from kinlog.stages.fuse.builtin.base import WeightedMethod
from kinlog.stages.fuse.core import Stacked
from kinlog.stages.fuse.streaming import WeightedStream
from kinlog.types import Skeletons
from tests.conftest import command_app

BUILTIN = ("single", "average", "awf-paper", "confidence", "kalman", "pairwise-variance")
NAME = "median-test"


def _nanmedian(x: np.ndarray, axis: int) -> np.ndarray:
    with warnings.catch_warnings():  # a joint no sensor saw: NaN, as combine gives
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(x, axis=axis)


class MedianStream(WeightedStream):
    def finish(self, t_ns, x, v, fused, var):
        return _nanmedian(np.where(v[..., None], x, np.nan), axis=0), var


class Median(WeightedMethod):
    """The coordinate-wise median of the valid sensors (equal weights in the weights channel)."""

    frame_class = MedianStream

    def finish(self, st: Stacked, valid, fused, w, n, var, p, centered):
        return _nanmedian(np.where(valid[..., None], st.x, np.nan), axis=1), var


class BatchOnly(Median):
    frame_class = None


@pytest.fixture
def median():
    registry.register(NAME, Median())
    yield NAME
    registry.unregister(NAME)


# x offsets (m) of three sensors per frame; NaN = not seen. Frame 0: all three, frame 1:
# kinect2 missing, frame 2: only kinect3.
OFFSETS = np.array([[0.00, 0.10, 0.50],
                    [0.20, np.nan, 0.30],
                    [np.nan, np.nan, 0.70]])
SENSORS = ("kinect1", "kinect2", "kinect3")
# the joints sit at (j * 0.05, 1, 2.5) plus the offset along x
BASE = np.stack([np.arange(25) * 0.05, np.ones(25), np.full(25, 2.5)], axis=1)


def _aligned() -> dict[str, Skeletons]:
    t = np.arange(3, dtype=np.int64) * 33_333_333
    out = {}
    for i, s in enumerate(SENSORS):
        pos = np.repeat(BASE[None], 3, axis=0)
        pos[:, :, 0] += OFFSETS[:, i, None]
        out[s] = Skeletons.from_positions(s, t, pos, frame="kinect1")
    return out


# by hand: the median of the valid offsets per frame: (0, .1, .5) -> .1; (.2, .3) -> .25; (.7) -> .7
MEDIAN_X = np.array([0.10, 0.25, 0.70])


def _expected_x(off: np.ndarray) -> np.ndarray:
    return BASE[None, :, 0] + off[:, None]


def test_builtins_in_their_order_and_the_package_lists_them():
    assert registry.names()[:6] == BUILTIN
    assert registry.names() == fuse_stage.METHODS
    assert registry.streaming_names()[:6] == BUILTIN


def test_batch_fuse_uses_the_registered_method(median):
    res = fuse(_aligned(), FuseParams(method=median))
    assert res.method == median and res.summary["method"] == median
    np.testing.assert_allclose(res.fused.positions[..., 0], _expected_x(MEDIAN_X), atol=1e-12)
    np.testing.assert_array_equal(res.fused.positions[..., 1], 1.0)
    # the weights channel: equal weights over the valid sensors, renormalised
    w = res.weights.weights[:, :, 0]
    np.testing.assert_allclose(w, [[1 / 3, 1 / 3, 1 / 3], [0.5, 0.0, 0.5], [0.0, 0.0, 1.0]])
    assert res.n_sensors[:, 0].tolist() == [3, 2, 1]
    assert median in fuse_stage.METHODS  # read when asked


def test_streaming_fuse_uses_the_registered_method(median):
    st = _aligned()
    sf = StreamingFuser(FuseParams(method=median), SENSORS, 25)
    x = np.stack([st[s].positions for s in SENSORS], axis=1)
    v = np.stack([st[s].valid for s in SENSORS], axis=1)
    frames = [sf.push(x[k], v[k], np.full((3, 25), 2, np.uint8)) for k in range(3)]
    assert sf.lag == 0 and sf.flush() == []
    got = np.stack([f.positions[:, 0] for f in frames])
    np.testing.assert_allclose(got, _expected_x(MEDIAN_X), atol=1e-12)


def test_method_without_a_streaming_form_is_refused_clearly():
    registry.register("batch-only-test", BatchOnly())
    try:
        assert "batch-only-test" not in registry.streaming_names()
        res = fuse(_aligned(), FuseParams(method="batch-only-test"))  # batch works
        np.testing.assert_allclose(res.fused.positions[..., 0], _expected_x(MEDIAN_X), atol=1e-12)
        with pytest.raises(ParameterError, match="'batch-only-test' has no streaming form") as err:
            StreamingFuser(FuseParams(method="batch-only-test"), SENSORS, 25)
        assert "pairwise-variance" in str(err.value)  # names the methods that have one
    finally:
        registry.unregister("batch-only-test")


def test_leave_one_out_uses_the_registered_method(median):
    out = fuse_leave_one_out(_aligned(), FuseParams(method=median))
    # by hand, the median (= mean of two, or the one) of the other sensors' offsets
    expect = {"kinect1": [0.30, 0.30, 0.70],   # (.1, .5), (.3), (.7)
              "kinect2": [0.25, 0.25, 0.70],   # (0, .5), (.2, .3), (.7)
              "kinect3": [0.05, 0.20, np.nan]}  # (0, .1), (.2), none
    for s in SENSORS:
        np.testing.assert_allclose(out[s].positions[..., 0], _expected_x(np.array(expect[s])), atol=1e-12)
    assert out["kinect3"].valid[2].sum() == 0


def test_params_and_pipeline_validation_use_the_registry(median, tmp_path: Path):
    from kinlog.pipeline.config import load_pipeline

    toml = tmp_path / "p.toml"
    toml.write_text(f'[pipeline]\nname = "t"\n[fuse]\nmethod = "{median}"\n')
    assert load_pipeline(toml).fuse.method == median
    toml.write_text('[pipeline]\nname = "t"\n[fuse]\nmethod = "no-such-method"\n')
    with pytest.raises(ParameterError) as err:
        load_pipeline(toml)
    msg = str(err.value)
    assert str(toml) in msg and "fuse.method" in msg and "no-such-method" in msg
    assert all(n in msg for n in (*BUILTIN, median))  # the registered names, the new one too


def test_unregistered_is_refused_everywhere():
    assert NAME not in registry.names()
    with pytest.raises(ParameterError, match="must be one of single, average, awf-paper"):
        registry.get(NAME)
    with pytest.raises(ParameterError, match=NAME):
        FuseParams(method=NAME)
    with pytest.raises(ParameterError):
        registry.unregister(NAME)
    with pytest.raises(ParameterError, match="already registered"):
        registry.register("average", Median())
    with pytest.raises(ParameterError, match="FusionMethod protocol"):
        registry.register("not-a-method", object())  # type: ignore[arg-type]


def _aligned_mcap(folder: Path) -> Path:
    path = folder / "aligned.mcap"
    with McapOut(path, Provenance("align", "session-reg")) as out:
        for sk in _aligned().values():
            out.write_skeletons("aligned", sk)
    return path


def test_cli_method_choices_come_from_the_registry(median, tmp_path: Path):
    import kinlog.cli.fuse as cli_fuse

    app = command_app(cli_fuse)
    path = _aligned_mcap(tmp_path)
    out = tmp_path / "fused.mcap"
    res = CliRunner().invoke(app, ["fuse", str(path), "-o", str(out), "--method", median])
    assert res.exit_code == 0, (res.output, res.exception)
    sk, method, _n = read_fused(out)
    assert method == median
    np.testing.assert_allclose(sk.positions[..., 0], _expected_x(MEDIAN_X), atol=1e-6)  # float32 on disk
    registry.unregister(median)
    try:
        res = CliRunner().invoke(app, ["fuse", str(path), "-o", str(tmp_path / "f2.mcap"), "--method", median])
        assert res.exit_code != 0 and isinstance(res.exception, ParameterError)
        assert "must be one of" in str(res.exception) and not (tmp_path / "f2.mcap").exists()
    finally:
        registry.register(median, Median())  # the fixture removes it


def test_builtin_names_are_the_light_list() -> None:
    """Pipeline validation before the registry is loaded uses ``METHOD_NAMES``: the same names."""
    from kinlog.params.fuse import METHOD_NAMES
    from kinlog.stages.fuse.builtin import BUILTIN

    assert tuple(name for name, _ in BUILTIN) == METHOD_NAMES


def test_cli_method_accepts_the_old_default_name() -> None:
    from kinlog.cli.fuse import method_name

    assert method_name("kinlog") == "pairwise-variance"
    assert method_name("average") == "average"
