"""Export to TRC, C3D and CSV: a uniform grid (gaps kept), the lab frame, and the files opened by
the readers a gait lab uses (OpenSim, Pose2Sim's TRC parsing, ezc3d, c3d, pandas)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from kinlog.adapters.export import export
from kinlog.adapters.trc import read_trc
from kinlog.errors import InputError, OutputError, ParameterError
from kinlog.io import McapOut, Provenance, input_record
from kinlog.joints import KINECT_V2
from kinlog.stages.frames import apply
from kinlog.types import SensorInfo, Skeletons
from tests.conftest import make_raw
from tests.stages.walker_toy import walker

NJ = len(KINECT_V2)
RATE = 30.0
GAP = 0.1  # align's default gap bound
HOLE = 1, 10, 17  # joint 1 missing in frames 10..16 (> 0.1 s: stays missing)
BLIP = 5, 20  # joint 5 missing in frame 20 only (bridged)


def _times(rng) -> np.ndarray:
    """Arrival times with jitter (intervals 17-50 ms) and a 300 ms hole (frames 60-68 dropped)."""
    k = np.arange(120)
    t = 5_000_000_000 + k * 33_333_333 + rng.integers(-8_000_000, 8_000_000, k.size)
    keep = (k < 60) | (k > 68)
    return t[keep].astype(np.int64)


def _linear(t_ns: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    s = (t_ns - 5_000_000_000) / 1e9
    return a[None] + b[None] * s[:, None, None]


@pytest.fixture
def session(tmp_path, rng):
    """S/raw.mcap (nominal 30 Hz) and S/fused.mcap: every joint moves linearly (interpolation is exact)."""
    t = _times(rng)
    a, b = rng.normal(0, 1, (NJ, 3)), rng.normal(0, 0.5, (NJ, 3))
    pos = _linear(t, a, b)
    pos[HOLE[1]:HOLE[2], HOLE[0]] = np.nan
    pos[BLIP[1], BLIP[0]] = np.nan
    sk = Skeletons.from_positions("fused", t, pos, "kinect3")
    raw = tmp_path / "raw.mcap"
    with McapOut(raw, Provenance("simulate", "sess")) as out:
        out.write_raw(make_raw("kinect3", 6, rng), SensorInfo("kinect3", nominal_rate_hz=RATE))
    fused = tmp_path / "fused.mcap"
    with McapOut(fused, Provenance("fuse", "sess", inputs=(input_record(raw, "simulate"),))) as out:
        out.write_fused(sk, "average", np.full((sk.n_frames, NJ), 2, dtype=np.uint8))
        out.write_skeletons("aligned", Skeletons.from_positions("kinect1", t, pos + 1.0, "kinect3"))
    return fused, sk, a, b


def _expected(sk: Skeletons, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grid ns, positions, valid) by hand: valid where the valid samples around a grid time are
    at most GAP apart (or one sits on it)."""
    t = sk.t_ns
    grid = t[0] + np.rint(np.arange(int((t[-1] - t[0]) * RATE / 1e9) + 1) * 1e9 / RATE).astype(np.int64)
    valid = np.zeros((grid.size, NJ), bool)
    for j in range(NJ):
        tj = t[sk.valid[:, j]]
        i = np.searchsorted(tj, grid, side="right") - 1
        prev, nxt = tj[np.clip(i, 0, tj.size - 1)], tj[np.clip(i + 1, 0, tj.size - 1)]
        valid[:, j] = (prev == grid) | ((i >= 0) & (i + 1 < tj.size) & (nxt - prev <= GAP * 1e9))
    return grid, np.where(valid[..., None], _linear(grid, a, b), np.nan), valid


def test_trc_is_uniform_and_keeps_long_gaps(tmp_path, session):
    fused, sk, a, b = session
    s = export(fused, tmp_path / "walk.trc", "trc")
    grid, want, valid = _expected(sk, a, b)
    assert s["rate_hz"] == RATE and "nominal rate of kinect3" in s["rate_source"] and s["max_gap_s"] == GAP
    trc = read_trc(tmp_path / "walk.trc")
    assert trc.rate_hz == RATE and trc.units == "m" and trc.markers == list(KINECT_V2.joints)
    np.testing.assert_allclose(trc.t_s, np.arange(grid.size) / RATE, atol=1e-9)
    np.testing.assert_array_equal(np.isfinite(trc.positions).all(axis=2), valid)
    np.testing.assert_allclose(trc.positions, want, atol=1e-9)
    assert not valid[:, HOLE[0]][np.abs(grid - sk.t_ns[HOLE[1]]) < 100_000_000].all()  # the hole stayed
    assert valid[:, BLIP[0]].sum() > valid[:, HOLE[0]].sum()
    # the 300 ms of dropped frames are missing for every joint
    dropped = (grid > sk.t_ns[59] + 1e8) & (grid < sk.t_ns[60] - 1e8)
    assert dropped.sum() >= 3 and not valid[dropped].any()
    assert trc.meta["kinlog_frame"] == "kinect3" and trc.meta["kinlog_transform"].startswith("1.0,0.0,0.0,0.0")
    s = export(fused, tmp_path / "r60.trc", "trc", rate=60.0, units="mm")
    trc60 = read_trc(tmp_path / "r60.trc")
    assert trc60.rate_hz == 60.0 and trc60.units == "mm" and s["rate_source"] == "--rate"
    np.testing.assert_allclose(trc60.positions[::2][: grid.size], want * 1000, atol=1e-6)


def test_trc_opens_in_opensim(tmp_path, session):
    import opensim as osim  # the interop extra, which make installs
    fused, sk, a, b = session
    out = tmp_path / "walk.trc"
    export(fused, out, "trc")
    grid, want, valid = _expected(sk, a, b)
    table = osim.TimeSeriesTableVec3(str(out))
    assert table.getNumRows() == grid.size and list(table.getColumnLabels()) == list(KINECT_V2.joints)
    assert float(table.getTableMetaDataAsString("DataRate")) == RATE
    assert table.getTableMetaDataAsString("Units") == "m"
    np.testing.assert_allclose(np.array(table.getIndependentColumn()), np.arange(grid.size) / RATE, atol=1e-9)
    flat_table = table.flatten()  # keep it alive: getMatrix() is a view into it
    flat = flat_table.getMatrix().to_numpy().reshape(grid.size, NJ, 3)
    np.testing.assert_allclose(flat, want, atol=1e-9)  # NaN exactly where missing
    markers = osim.TRCFileAdapter().read(str(out))["markers"]
    assert markers.getNumRows() == grid.size and markers.getNumColumns() == NJ
    ref = osim.MarkersReference(str(out), osim.SetMarkerWeights())
    assert ref.getNumRefs() == NJ and ref.getSamplingFrequency() == RATE
    assert ref.getMarkerTable().getNumRows() == grid.size
    assert ref.getValidTimeRange().get(1) == pytest.approx((grid.size - 1) / RATE)


def _pose2sim_read_trc(path):
    """Pose2Sim's TRC reading (Pose2Sim 0.10.49, ``Pose2Sim.common.read_trc``), step by step:
    five header lines; marker names every third field of line 4 from the third; the data by
    ``pandas.read_csv(sep="\\t", skiprows=4)`` without the first two and the unnamed columns.
    (Pose2Sim itself is not a test dependency: it pulls in PySide6, OpenVINO and OpenCV.)"""
    import pandas as pd

    with open(path) as fh:
        header = [next(fh) for _ in range(5)]
    markers = [m.strip() for m in header[3].split("\t")[2::3] if m.strip()]
    df = pd.read_csv(path, sep="\t", skiprows=4, encoding="utf-8")
    frames, times = df.iloc[:, 0], df.iloc[:, 1]
    data = df.drop(df.columns[[0, 1]], axis=1)
    data = data.loc[:, ~data.columns.str.startswith("Unnamed")]
    return data, frames, times, markers, header


def test_trc_read_the_pose2sim_way(tmp_path, session):
    fused, sk, a, b = session
    export(fused, tmp_path / "walk.trc", "trc")
    grid, want, _ = _expected(sk, a, b)
    data, frames, times, markers, header = _pose2sim_read_trc(tmp_path / "walk.trc")
    assert markers == list(KINECT_V2.joints) and data.shape == (grid.size, 3 * NJ)
    assert frames.tolist() == list(range(1, grid.size + 1))
    np.testing.assert_allclose(times.to_numpy(), np.arange(grid.size) / RATE, atol=1e-9)
    np.testing.assert_allclose(data.to_numpy(dtype=float).reshape(grid.size, NJ, 3), want, atol=1e-9)
    assert header[2].split("\t")[0] == "30" and header[2].split("\t")[4] == "m"


def test_c3d_in_ezc3d_and_c3d(tmp_path, session):
    import c3d
    import ezc3d  # the interop extra, which make installs

    fused, sk, a, b = session
    out = tmp_path / "walk.c3d"
    s = export(fused, out, "c3d")
    grid, want, valid = _expected(sk, a, b)
    assert s["units"] == "mm" and s["frames"] == grid.size
    f = ezc3d.c3d(str(out))
    pts = f["data"]["points"]  # (4, markers, frames)
    assert pts.shape == (4, NJ, grid.size)
    assert f["parameters"]["POINT"]["RATE"]["value"][0] == RATE
    assert f["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert f["parameters"]["POINT"]["LABELS"]["value"] == list(KINECT_V2.joints)
    assert f["parameters"]["KINLOG"]["FRAME"]["value"] == ["kinect3"]
    np.testing.assert_array_equal(np.isnan(pts[0].T), ~valid)
    np.testing.assert_allclose(pts[:3].transpose(2, 1, 0), want * 1000, rtol=1e-6, atol=1e-3)
    with open(out, "rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # c3d warns that there is no analog data
        r = c3d.Reader(fh)
        assert r.point_rate == RATE and r.point_used == NJ
        frames = [p for _i, p, _a in r.read_frames()]
    assert len(frames) == grid.size
    got = np.stack(frames)
    np.testing.assert_array_equal(got[..., 3] < 0, ~valid)
    np.testing.assert_allclose(got[..., :3][valid], want[valid] * 1000, rtol=1e-6, atol=1e-3)


def test_csv_wide_and_long_in_plain_pandas(tmp_path, session):
    import pandas as pd  # the interop extra, which make installs
    fused, sk, a, b = session
    grid, want, valid = _expected(sk, a, b)
    s = export(fused, tmp_path / "w.csv", "csv")
    df = pd.read_csv(tmp_path / "w.csv")
    assert s["form"] == "wide" and df.shape == (grid.size, 4 + 3 * NJ + 2)  # + the two knee flexion columns
    assert list(df.columns[:7]) == ["frame", "time_s", "time_ns", "coord_frame", "SpineBase_x_m", "SpineBase_y_m",
                                    "SpineBase_z_m"]
    assert (df["coord_frame"] == "kinect3").all() and df["time_ns"].tolist() == grid.tolist()
    np.testing.assert_allclose(df.iloc[:, 4:4 + 3 * NJ].to_numpy().reshape(grid.size, NJ, 3), want, atol=1e-12)
    side = json.loads((tmp_path / "w.csv.json").read_text())
    assert side["frame"] == "kinect3" and side["transform"] == np.eye(4).tolist() and side["rate_hz"] == RATE
    export(fused, tmp_path / "mm.csv", "csv", units="mm")
    assert "SpineBase_x_mm" in pd.read_csv(tmp_path / "mm.csv").columns
    s = export(fused, tmp_path / "l.csv", "csv", ["fused", "aligned"], csv_form="long")
    long = pd.read_csv(tmp_path / "l.csv")
    assert list(long.columns) == ["time_ns", "sensor", "body", "joint", "x", "y", "z", "state", "frame"]
    assert len(long) == 2 * grid.size * NJ and set(long["frame"]) == {"kinect3"}
    f = long[long.sensor == "fused"]
    np.testing.assert_allclose(f[["x", "y", "z"]].to_numpy().reshape(grid.size, NJ, 3), want, atol=1e-12)
    with pytest.raises(ParameterError, match="always in metres"):
        export(fused, tmp_path / "g.csv", "csv", csv_form="long", units="mm")


def test_lab_frame_export(tmp_path, rng):
    from scipy.spatial.transform import Rotation

    from kinlog.types import RigidTransform

    world = walker(n=600)
    cam = RigidTransform(Rotation.from_euler("xyz", [8, 150, 3], degrees=True).as_matrix(), np.array([0.4, -1.0, 3.2]))
    t = 1_000_000_000 + np.arange(600, dtype=np.int64) * 33_333_333
    sk = Skeletons.from_positions("fused", t, cam.apply(world), "kinect3")
    fused = tmp_path / "fused.mcap"
    with McapOut(fused, Provenance("fuse", "sess")) as out:
        out.write_fused(sk, "average", np.full((sk.n_frames, NJ), 2, dtype=np.uint8))
    s = export(fused, tmp_path / "lab.trc", "trc", frame="lab", rate=RATE)
    T = np.array(s["transform"])
    assert s["frame"] == "lab" and s["source_frame"] == "kinect3" and s["lab"]["method"] == "walking"
    trc = read_trc(tmp_path / "lab.trc")
    assert trc.meta["kinlog_frame"] == "lab" and trc.meta["kinlog_source_frame"] == "kinect3"
    np.testing.assert_allclose(np.array(trc.meta["kinlog_transform"].split(","), float).reshape(4, 4), T, atol=0)
    np.testing.assert_allclose(trc.positions, apply(T, sk.positions), atol=1e-9)
    # lab = world up to a shift: y up, x forward, the stance foot joints at y = 0
    np.testing.assert_allclose(T[:3, :3] @ cam.rotation, np.eye(3), atol=1e-6)
    assert np.nanmin(trc.positions[:, KINECT_V2.index("FootLeft"), 1]) == pytest.approx(0.0, abs=1e-6)
    s = export(fused, tmp_path / "lab.c3d", "c3d", frame="lab")
    import ezc3d  # the interop extra, which make installs
    kg = ezc3d.c3d(str(tmp_path / "lab.c3d"))["parameters"]["KINLOG"]
    assert kg["FRAME"]["value"] == ["lab"]
    np.testing.assert_allclose(np.array(kg["TRANSFORM"]["value"]).reshape(4, 4), T, atol=1e-6)


def test_bad_parameters_and_outputs(tmp_path, session, rng):
    fused, _, _, _ = session
    with pytest.raises(ParameterError, match="holds one skeleton; 2 series selected"):
        export(fused, tmp_path / "b.trc", "trc", ["fused", "aligned"])
    with pytest.raises(InputError, match=r"no channel '/clean/kinect9/body'.*--topic"):
        export(fused, tmp_path / "d.trc", "trc", ["/clean/kinect9/body"])
    for kw, msg in (({"rate": 0.0}, "--rate must be a positive"), ({"frame": "world"}, "--frame 'world'"),
                    ({"max_gap_s": -1.0}, "--max-gap must be > 0"), ({"csv_form": "tall"}, "--csv-form 'tall'")):
        with pytest.raises(ParameterError, match=msg):
            export(fused, tmp_path / "x.trc", "trc", **kw)
    with pytest.raises(ParameterError, match="--format 'bvh'"):
        export(fused, tmp_path / "e.bvh", "bvh")
    raw = tmp_path / "raw.mcap"
    before = raw.read_bytes()
    with pytest.raises(OutputError, match="raw recording"):
        export(fused, raw, "trc")
    assert raw.read_bytes() == before
    with pytest.raises(OutputError, match="overwrite the input"):
        export(fused, fused, "c3d")


def test_no_fused_channel(tmp_path, rng):
    p = tmp_path / "raw.mcap"
    with McapOut(p, Provenance("simulate", "s")) as out:
        out.write_raw(make_raw("kinect1", 5, rng))
    with pytest.raises(InputError, match=r"no fused skeleton .*skeleton channels: /kinect/kinect1/body.*--topic"):
        export(p, tmp_path / "x.trc", "trc")


@pytest.mark.slow
def test_cli_export_prints_the_transform(tmp_path, session):
    fused, _, _, _ = session
    out = tmp_path / "walk.trc"
    r = subprocess.run([sys.executable, "-m", "kinlog.cli", "export", str(fused), "--format", "trc", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "30 Hz (nominal rate of kinect3" in r.stdout and "frame kinect3" in r.stdout
    r = subprocess.run([sys.executable, "-m", "kinlog.cli", "export", str(fused), "--format", "trc", "--frame", "lab",
                        "-o", str(tmp_path / "x.trc")], capture_output=True, text=True)
    # a linear drift is no gait: one clear error, nothing written
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "lab frame" in r.stderr
    assert not (tmp_path / "x.trc").exists()
