"""kinlog import trc|c3d: mocap files into /reference (marker map, units, rate, kinlog's own
exports round-tripping to 0.1 mm), and one clear error per bad file."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

from kinlog.adapters.export import export
from kinlog.adapters.mocap import load_marker_map, read_mocap
from kinlog.errors import FormatError, InputError, OutputError, SchemaError
from kinlog.io import McapOut, Provenance, Recording, read_reference
from kinlog.joints import AZURE_KINECT, KINECT_V2
from kinlog.stages.uniform import to_uniform
from kinlog.tasks.importers import import_reference
from kinlog.types import Skeletons
from tests.conftest import make_raw
from tests.stages.walker_toy import walker

NJ = len(KINECT_V2)


@pytest.fixture
def session(tmp_path, rng):
    """S/raw.mcap and S/fused.mcap of the toy walker in a camera frame, with missing joints."""
    from scipy.spatial.transform import Rotation

    from kinlog.types import RigidTransform

    cam = RigidTransform(Rotation.from_euler("xyz", [5, 170, 2], degrees=True).as_matrix(), np.array([0.2, -0.9, 3.0]))
    pos = cam.apply(walker(n=300))
    pos[rng.random(pos.shape[:2]) < 0.05] = np.nan
    t = 2_000_000_000 + np.arange(300, dtype=np.int64) * 33_333_333
    sk = Skeletons.from_positions("fused", t, pos, "kinect3")
    d = tmp_path / "S"
    d.mkdir()
    with McapOut(d / "raw.mcap", Provenance("simulate", "sess-42")) as out:
        out.write_raw(make_raw("kinect3", 4, rng))
    with McapOut(d / "fused.mcap", Provenance("fuse", "sess-42")) as out:
        out.write_fused(sk, "average", np.full((sk.n_frames, NJ), 2, dtype=np.uint8))
    return d, sk


@pytest.mark.parametrize(("fmt", "frame", "tol_m"), [("trc", "reference", 0.0), ("trc", "lab", 0.0),
                                                     ("c3d", "reference", 1e-4), ("c3d", "lab", 1e-4)])
def test_export_then_import_round_trips(tmp_path, session, fmt, frame, tol_m):
    d, sk = session
    f = tmp_path / f"walk.{fmt}"
    s = export(d / "fused.mcap", f, fmt, frame=frame, rate=30.0)
    out = import_reference(f, tmp_path / "ref.mcap")
    ref = read_reference(tmp_path / "ref.mcap")
    sent = to_uniform(sk, 30.0, 0.1)  # what export wrote: single missing frames bridged
    T = np.array(s["transform"])
    want = sent.positions @ T[:3, :3].T + T[:3, 3]
    assert ref.joint_set is KINECT_V2 and ref.frame == ("kinect3" if frame == "reference" else "lab")
    assert ref.rate_hz == 30.0 and ref.units == ("m" if fmt == "trc" else "mm") and ref.format == fmt
    np.testing.assert_array_equal(ref.valid, sent.valid)
    np.testing.assert_array_equal(ref.t_ns - ref.t_ns[0], sent.t_ns - sent.t_ns[0])
    assert np.nanmax(np.abs(ref.positions - want)) <= tol_m  # 0.1 mm (C3D stores float32 mm)
    np.testing.assert_allclose(np.array(ref.file_metadata["transform"].split(","), float).reshape(4, 4),
                               np.array(s["transform"]), atol=1e-6)
    assert out["unused_markers"] == [] and out["joints_without_marker"] == []


def _pig_trc(path, rows):
    """A Plug-in Gait-style TRC in mm at 100 Hz, Vicon 'Subject:' prefixes, one unknown marker."""
    labels = ["Sub:LASI", "Sub:RASI", "Sub:LPSI", "Sub:RPSI", "LKNE", "RKJC", "LHJC", "XYZ"]
    lines = ["PathFileType\t4\t(X/Y/Z)\tpig.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"100\t100\t{len(rows)}\t{len(labels)}\tmm\t100\t1\t{len(rows)}",
             "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
             "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, len(labels) + 1)), ""]
    for k, r in enumerate(rows):
        lines.append("\t".join([str(k + 1), f"{k / 100:.2f}"] + ["" if np.isnan(v) else f"{v:.3f}" for v in r]))
    path.write_text("\n".join(lines) + "\n")
    return labels


def test_plug_in_gait_names_units_and_means(tmp_path):
    rng = np.random.default_rng(7)
    rows = rng.normal(0, 500, (4, 24)).round(3)
    rows[2, 0:3] = np.nan  # LASI missing in frame 2: the pelvis mean is missing there
    _pig_trc(tmp_path / "pig.trc", rows)
    ref, s = read_mocap(tmp_path / "pig.trc")
    pts = rows.reshape(4, 8, 3) / 1000.0
    js = KINECT_V2
    np.testing.assert_allclose(ref.positions[:, js.index("HipLeft")], pts[:, 6])
    np.testing.assert_allclose(ref.positions[:, js.index("KneeLeft")], pts[:, 4])
    np.testing.assert_allclose(ref.positions[:, js.index("KneeRight")], pts[:, 5])
    pelvis = pts[:, :4].mean(axis=1)
    np.testing.assert_allclose(ref.positions[[0, 1, 3], js.index("SpineBase")], pelvis[[0, 1, 3]])
    assert not ref.valid[2, js.index("SpineBase")] and ref.valid[2, js.index("HipLeft")]
    assert ref.mapped_from[js.index("SpineBase")] == "Sub:LASI+Sub:RASI+Sub:LPSI+Sub:RPSI"
    assert ref.rate_hz == 100.0 and ref.units == "mm" and ref.frame == "mocap"
    np.testing.assert_array_equal(ref.t_ns, [0, 10_000_000, 20_000_000, 30_000_000])
    assert s["unused_markers"] == ["XYZ"] and "HeadLeft" not in s["joints"]
    assert not ref.valid[:, js.index("Head")].any()


def test_a_c3d_written_by_the_c3d_package(tmp_path):
    """A C3D not from kinlog: integer point data with a scale, Azure-style joint-centre names."""
    import c3d

    rng = np.random.default_rng(3)
    labels = ["LHJC", "RHJC", "LKJC", "RKJC", "LAJC", "RAJC"]
    n = 12
    xyz = rng.normal(0, 400, (n, len(labels), 3))
    w = c3d.Writer(point_rate=120.0, point_scale=0.1, point_units="mm  ")
    frames = []
    for f in range(n):
        p = np.zeros((len(labels), 5), dtype=np.float32)
        p[:, :3] = xyz[f]
        if f == 5:
            p[2, 3] = -1.0  # LKJC invalid in frame 5
        frames.append((p, np.zeros((0, 0))))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w.add_frames(frames)
        w.set_point_labels(labels)
        with open(tmp_path / "v.c3d", "wb") as fh:
            w.write(fh)
    ref, s = read_mocap(tmp_path / "v.c3d")
    js = KINECT_V2
    assert ref.rate_hz == 120.0 and ref.units == "mm" and ref.n_frames == n
    np.testing.assert_allclose(ref.positions[:, js.index("HipLeft")], xyz[:, 0] / 1000, atol=1e-4)  # 0.1 mm steps
    np.testing.assert_allclose(ref.positions[:, js.index("SpineBase")], xyz[:, :2].mean(axis=1) / 1000, atol=1e-4)
    assert not ref.valid[5, js.index("KneeLeft")] and ref.valid[4, js.index("KneeLeft")]
    np.testing.assert_allclose(ref.t_ns, np.rint(np.arange(n) / 120.0 * 1e9).astype(np.int64))


def test_azure_labels_stay_azure(tmp_path, rng):
    pos = rng.normal(0, 1, (5, len(AZURE_KINECT), 3))
    sk = Skeletons.from_positions("fused", np.arange(5, dtype=np.int64) * 33_333_333, pos, "kinect1", AZURE_KINECT)
    p = tmp_path / "f.mcap"
    with McapOut(p, Provenance("fuse", "s")) as out:
        out.write_fused(sk, "average", np.ones((5, len(AZURE_KINECT)), dtype=np.uint8))
    export(p, tmp_path / "a.trc", "trc", rate=30.0)
    ref, _ = read_mocap(tmp_path / "a.trc")
    assert ref.joint_set is AZURE_KINECT
    np.testing.assert_array_equal(ref.positions, pos)


def test_into_a_session_folder_never_overwritten(tmp_path, session):
    d, _ = session
    export(d / "fused.mcap", tmp_path / "w.trc", "trc")
    s = import_reference(tmp_path / "w.trc", d)
    assert s["output"] == str(d / "reference.mcap")
    rec = Recording(d / "reference.mcap")
    assert rec.provenance.session_id == "sess-42" and rec.provenance.stage == "import"
    assert set(rec.channels) == {"/reference/body", "/reference/info"}
    before = (d / "reference.mcap").read_bytes()
    with pytest.raises(OutputError):
        import_reference(tmp_path / "w.trc", d)
    assert (d / "reference.mcap").read_bytes() == before


def _good_trc(tmp_path, session):
    d, _ = session
    export(d / "fused.mcap", tmp_path / "g.trc", "trc")
    return (tmp_path / "g.trc").read_text().splitlines()


def test_bad_trc_files(tmp_path, session):
    lines = _good_trc(tmp_path, session)
    cases = {
        "truncated.trc": (lines[:40], r"truncated.trc:\d+: 34 data rows, NumFrames says 300 \(truncated"),
        "short_row.trc": (lines[:10] + [lines[10].rsplit("\t", 3)[0]] + lines[11:],
                          r"short_row.trc:11: 74 fields, expected 77"),
        "text.trc": (lines[:8] + ["1\t0.1\t" + "\t".join(["abc"] * 75)] + lines[9:],
                     r"text.trc:9: a field is not a number"),
        "header.trc": (["hello"] + lines[1:], r"header.trc:1: not a TRC file"),
        "names.trc": (lines[:3] + ["Frame#\tTime\tA\t\t\tB"] + lines[4:],
                      r"names.trc:4: 2 marker names, NumMarkers says 25"),
        "units.trc": (lines[:2] + [lines[2].replace("\tm\t", "\tinch\t")] + lines[3:],
                      r"units.trc:3: unknown Units 'inch'"),
    }
    for name, (content, msg) in cases.items():
        p = tmp_path / name
        p.write_text("\n".join(content) + "\n")
        with pytest.raises(FormatError, match=msg):
            read_mocap(p)
        assert not (tmp_path / "ref.mcap").exists()
    with pytest.raises(InputError, match="nope.trc: file not found"):
        read_mocap(tmp_path / "nope.trc")


def test_bad_c3d_files(tmp_path, session, rng):
    d, _ = session
    export(d / "fused.mcap", tmp_path / "g.c3d", "c3d")
    good = (tmp_path / "g.c3d").read_bytes()
    (tmp_path / "garbage.c3d").write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    (tmp_path / "cut.c3d").write_bytes(good[: len(good) // 2])
    (tmp_path / "tiny.c3d").write_bytes(good[:100])
    bad_param = bytearray(good)
    bad_param[512 + 4:512 + 64] = rng.integers(0, 256, 60, dtype=np.uint8).tobytes()
    (tmp_path / "params.c3d").write_bytes(bytes(bad_param))
    for name, msg in (("garbage.c3d", "garbage.c3d: not a C3D file"), ("cut.c3d", "cut.c3d: truncated C3D"),
                      ("tiny.c3d", "tiny.c3d: not a C3D file"), ("params.c3d", "params.c3d: not a readable C3D")):
        with pytest.raises(FormatError, match=msg):
            read_mocap(tmp_path / name)


def test_unknown_markers_and_bad_maps(tmp_path):
    rows = np.zeros((2, 24))
    _pig_trc(tmp_path / "pig.trc", rows)
    text = (tmp_path / "pig.trc").read_text()
    for lb in ("Sub:LASI", "Sub:RASI", "Sub:LPSI", "Sub:RPSI", "LKNE", "RKJC", "LHJC"):
        text = text.replace(lb, lb.replace(":", "_") + "Q")
    (tmp_path / "odd.trc").write_text(text)
    with pytest.raises(FormatError, match=r"odd.trc: none of the file's 8 markers \(Sub_LASIQ, .*--marker-map"):
        read_mocap(tmp_path / "odd.trc")
    m = tmp_path / "map.toml"
    m.write_text('joint_set = "kinect_v2"\n[joints]\nKneeLeft = ["Sub_LASIQ"]\nHipLeft = [["LKNEQ", "LHJCQ"]]\n')
    ref, s = read_mocap(tmp_path / "odd.trc", marker_map=m)
    assert s["joints"] == {"HipLeft": "LKNEQ+LHJCQ", "KneeLeft": "Sub_LASIQ"} and s["marker_map"] == str(m)
    for body, exc, msg in (("joint_set = 'kinect_v2'\n[joints]\nElbowMiddle = ['A']\n", SchemaError,
                            "no joint 'ElbowMiddle'"),
                           ("joint_set = 'kinect_v9'\n[joints]\nHead = ['A']\n", SchemaError, "unknown joint set"),
                           ("[joints\n", FormatError, "not valid TOML"),
                           ("joint_set = 'kinect_v2'\n", FormatError, r"needs a \[joints\] table"),
                           ("[joints]\nHead = [1, 2]\n", FormatError, "expected a list of labels")):
        m.write_text(body)
        with pytest.raises(exc, match=rf"map.toml: .*{msg}"):
            load_marker_map(m)


def test_default_map_is_valid():
    mm = load_marker_map()
    assert mm.joint_set is KINECT_V2 and set(mm.joints) == set(KINECT_V2.joints)
    assert ("LHJC", "RHJC") in mm.joints["SpineBase"] and ("LKJC",) in mm.joints["KneeLeft"]


@pytest.mark.slow
def test_cli_import(tmp_path, session):
    d, _ = session
    export(d / "fused.mcap", tmp_path / "w.c3d", "c3d")
    r = subprocess.run([sys.executable, "-m", "kinlog.cli", "import", "c3d", str(tmp_path / "w.c3d"), "-o", str(d)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "300 frames at 30 Hz in mm, frame kinect3; 25 joints of kinect_v2" in r.stdout
    (tmp_path / "bad.trc").write_text("PathFileType\t4\n")
    r = subprocess.run([sys.executable, "-m", "kinlog.cli", "import", "trc", str(tmp_path / "bad.trc"), "-o",
                        str(tmp_path / "x.mcap")], capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "bad.trc:1: not a TRC file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.mcap").exists()
