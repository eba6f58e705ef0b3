"""NTU RGB+D .skeleton importer: exact values, session naming, bad input, real files."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinlog.adapters.export import export
from kinlog.adapters.ntu import parse_ntu_name, read_ntu, read_ntu_session
from kinlog.errors import FormatError, OutputError, ParameterError
from kinlog.io import Recording, read_infos, read_raw
from kinlog.tasks.importers import import_ntu

NTU_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ntu"


def _tok(v: float) -> str:
    return f"{v:.7g}"


def ntu_frames(rng: np.random.Generator, n: int, bodies: list[int] | None = None) -> list[list[dict]]:
    """n frames; bodies[i] bodies in frame i (default 1); values as the text will hold them."""
    bodies = bodies or [1] * n
    out = []
    for i in range(n):
        fr = []
        for b in range(bodies[i]):
            vals = rng.normal(0, 1, size=(25, 11))
            vals[:, 2] += 3.0
            # values as written (7 significant digits), so the parser must return them exactly
            toks = [[_tok(v) for v in row] for row in vals]
            state = rng.integers(0, 3, size=25)
            state[state == 0] = 2
            fr.append({"id": 72057594037930000 + 10 * b + i % 3, "toks": toks, "state": state})
        out.append(fr)
    return out


def write_ntu(path: Path, frames: list[list[dict]], declared: int | None = None) -> list[str]:
    lines = [str(len(frames) if declared is None else declared)]
    for fr in frames:
        lines.append(str(len(fr)))
        for body in fr:
            lines.append(f"{body['id']} 0 1 1 1 1 0 0.2605858 -0.1533665 2")
            lines.append("25")
            for toks, st in zip(body["toks"], body["state"], strict=True):
                lines.append(" ".join(toks) + f" {st}")
    path.write_text("\n".join(lines) + "\n")
    return lines


@pytest.fixture
def ntu_file(tmp_path, rng):
    frames = ntu_frames(rng, 6, [1, 2, 0, 1, 1, 1])
    p = tmp_path / "S002C003P004R001A010.skeleton"
    write_ntu(p, frames)
    return p, frames


def test_name_and_sensor():
    n = parse_ntu_name("/x/S001C002P003R004A024.skeleton")
    assert n is not None and n.camera == 2 and n.sensor == "kinect2" and n.performance == "S001P003R004A024"
    assert parse_ntu_name("walk.skeleton") is None


def test_values_exact(ntu_file):
    p, frames = ntu_file
    f = read_ntu(p)
    raw = f.raw
    assert raw.sensor == "kinect3"
    assert raw.n_frames == 6 and raw.max_bodies == 2
    assert raw.body_count.tolist() == [1, 2, 0, 1, 1, 1]
    np.testing.assert_array_equal(raw.t_ns, [0, 33333333, 66666667, 100000000, 133333333, 166666667])
    np.testing.assert_array_equal(raw.device_t_ns, raw.t_ns)
    for i, fr in enumerate(frames):
        for b, body in enumerate(fr):
            want = np.array([[float(t) for t in row[:3]] for row in body["toks"]])
            np.testing.assert_array_equal(raw.positions[i, b], want)  # exact, not approximate
            np.testing.assert_array_equal(raw.state[i, b], body["state"])
            assert raw.body_id[i, b] == body["id"]
            quat = np.array([[float(t) for t in row[7:11]] for row in body["toks"]])
            np.testing.assert_array_equal(f.extras.orientation_wxyz[i, b], quat)
    assert np.isnan(raw.positions[2]).all() and np.isnan(raw.positions[0, 1]).all()


def test_not_tracked_zero_joint_is_nan(tmp_path, rng):
    frames = ntu_frames(rng, 2)
    frames[1][0]["toks"][7][:3] = ["0", "0", "0"]
    frames[1][0]["state"][7] = 0
    p = tmp_path / "S001C001P001R001A001.skeleton"
    write_ntu(p, frames)
    raw = read_ntu(p).raw
    assert np.isnan(raw.positions[1, 0, 7]).all() and raw.state[1, 0, 7] == 0
    assert np.isfinite(raw.positions[0, 0, 7]).all()


def test_session_naming_and_refusals(tmp_path, rng):
    paths = []
    for c in (3, 1, 2):
        p = tmp_path / f"S001C00{c}P002R001A024.skeleton"
        write_ntu(p, ntu_frames(rng, 3))
        paths.append(p)
    s = read_ntu_session(paths)
    assert list(s.raws) == ["kinect1", "kinect2", "kinect3"]
    assert s.infos["kinect2"].source == "S001C002P002R001A024.skeleton"
    assert s.performance == "S001P002R001A024"
    other = tmp_path / "S001C004P002R002A024.skeleton"
    write_ntu(other, ntu_frames(rng, 3))
    with pytest.raises(ParameterError, match="different performances"):
        read_ntu_session(paths + [other])
    with pytest.raises(ParameterError, match="camera given twice"):
        read_ntu_session([paths[0], paths[0]])


# --- bad input: file and line in the message; --skip-bad-frames leaves frames out -------------


def _lines_of(p: Path) -> list[str]:
    return p.read_text().splitlines()


def _frame_start(lines: list[str], k: int) -> int:
    """0-based line index of frame k (each body = 27 lines)."""
    i = 1
    for _ in range(k):
        i += 1 + int(lines[i]) * 27
    return i


def test_non_numeric_value(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    lines = write_ntu(p, ntu_frames(rng, 5))
    bad_line = _frame_start(lines, 2) + 3 + 4  # frame 2, joint 4
    toks = lines[bad_line].split()
    toks[1] = "1.2x"
    lines[bad_line] = " ".join(toks)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=rf"{p.name}:{bad_line + 1}: frame 2: non-numeric value '1.2x'"):
        read_ntu(p)
    f = read_ntu(p, skip_bad_frames=True)
    assert f.raw.n_frames == 4 and f.bad.count == 1 and f.bad.skipped[0][:2] == (2, bad_line + 1)
    assert f.frame_index.tolist() == [0, 1, 3, 4]
    # a skipped frame keeps its slot in time
    np.testing.assert_array_equal(f.raw.t_ns, np.rint(np.array([0, 1, 3, 4]) * 1e9 / 30).astype(np.int64))


def test_wrong_field_count(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    lines = write_ntu(p, ntu_frames(rng, 4))
    bad_line = _frame_start(lines, 1) + 3 + 10
    lines[bad_line] = " ".join(lines[bad_line].split()[:9])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=rf":{bad_line + 1}: frame 1: joint line 10 has 9 fields, expected 12"):
        read_ntu(p)
    assert read_ntu(p, skip_bad_frames=True).frame_index.tolist() == [0, 2, 3]


def test_bad_tracking_state(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    lines = write_ntu(p, ntu_frames(rng, 3))
    bad_line = _frame_start(lines, 0) + 3
    lines[bad_line] = " ".join(lines[bad_line].split()[:11] + ["7"])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=rf":{bad_line + 1}: frame 0: joint line 0: tracking state '7'"):
        read_ntu(p)


def test_truncated_file(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    lines = write_ntu(p, ntu_frames(rng, 4))
    cut = _frame_start(lines, 3) + 10
    p.write_text("\n".join(lines[:cut]) + "\n")
    with pytest.raises(FormatError, match=r"frame 3: file ends inside frame 3 \(truncated file\)"):
        read_ntu(p)
    f = read_ntu(p, skip_bad_frames=True)
    assert f.raw.n_frames == 3 and f.bad.count == 1 and not f.bad.notes


def test_frame_count_disagrees(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    write_ntu(p, ntu_frames(rng, 3), declared=5)
    with pytest.raises(FormatError, match=rf"{p.name}:1: the header says 5 frames but the file holds 3"):
        read_ntu(p)
    f = read_ntu(p, skip_bad_frames=True)
    assert f.raw.n_frames == 3 and f.bad.count == 0 and f.bad.notes == ["the header says 5 frames but the file holds 3"]


def test_broken_body_count_resyncs(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    lines = write_ntu(p, ntu_frames(rng, 5))
    k = _frame_start(lines, 2)
    lines[k] = "one"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=rf":{k + 1}: frame 2: expected a body count"):
        read_ntu(p)
    f = read_ntu(p, skip_bad_frames=True)
    # frame 2 is lost, resync finds frame 3, which keeps its index (and so its time)
    assert f.frame_index.tolist() == [0, 1, 3, 4] and f.bad.count == 1 and not f.bad.notes


def test_empty_and_not_ntu(tmp_path):
    p = tmp_path / "a.skeleton"
    p.write_text("")
    with pytest.raises(FormatError, match="empty file"):
        read_ntu(p)
    p.write_text("hello world\n")
    with pytest.raises(FormatError, match=r"a.skeleton:1: expected the frame count"):
        read_ntu(p)


# --- round trip: import, export as CSV, compare with the source text ------------------------


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as fh:
        return list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))


def _check_csv_equals_source(csv_path: Path, sources: dict[str, Path]) -> int:
    rows = _csv_rows(csv_path)
    by = {}
    for r in rows:
        by.setdefault(r["sensor"], []).append(r)
    n = 0
    for sensor, src in sources.items():
        lines = src.read_text().splitlines()
        joint_lines = [ln.split() for ln in lines if len(ln.split()) == 12]
        got = by[sensor]
        assert len(got) == len(joint_lines)
        for r, toks in zip(got, joint_lines, strict=True):
            if r["x"] == "":  # a not-tracked 0 0 0 joint is stored as missing
                assert toks[11] == "0" and float(toks[0]) == float(toks[1]) == float(toks[2]) == 0.0
                continue
            assert (float(r["x"]), float(r["y"]), float(r["z"])) == (float(toks[0]), float(toks[1]), float(toks[2]))
            assert r["state"] == toks[11]
            n += 1
    return n


def test_roundtrip_import_export_csv(tmp_path, rng):
    srcs = {}
    for c in (1, 2):
        p = tmp_path / f"S001C00{c}P001R001A001.skeleton"
        write_ntu(p, ntu_frames(rng, 4, [1, 2, 1, 1]))
        srcs[f"kinect{c}"] = p
    out = tmp_path / "s" / "raw.mcap"
    summary = import_ntu(list(srcs.values()), out)
    assert summary["import"]["skipped_frames"] == 0
    rec = Recording(out)
    assert rec.provenance.stage == "import" and len(rec.provenance.inputs) == 2
    assert set(read_infos(out)) == {"kinect1", "kinect2"}
    with pytest.raises(OutputError):  # a raw recording is never overwritten
        import_ntu(list(srcs.values()), out)
    export(out, tmp_path / "raw.csv", "csv", ["raw"], csv_form="long")
    assert _check_csv_equals_source(tmp_path / "raw.csv", srcs) == 2 * 5 * 25


@pytest.mark.slow
def test_cli_import_skip_bad_frames(tmp_path, rng):
    p = tmp_path / "S001C001P001R001A001.skeleton"
    lines = write_ntu(p, ntu_frames(rng, 3))
    lines[_frame_start(lines, 1) + 5] = "x " * 12
    p.write_text("\n".join(lines) + "\n")
    out = tmp_path / "raw.mcap"
    r = subprocess.run([sys.executable, "-m", "kinlog.cli", "import", "ntu", str(p), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "error:" in r.stderr and f"{p.name}:" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "kinlog.cli", "import", "ntu", str(p), "-o", str(out),
                        "--skip-bad-frames"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "1 bad frames left out" in r.stdout
    assert read_raw(out)["kinect1"].n_frames == 2
    assert Recording(out).summary_record()["import"]["skipped_frames"] == 1


# --- the real NTU files (the repo's sibling shared/data/ntu) --------------------------------


def _real_files() -> list[Path]:
    files = sorted(NTU_DIR.glob("*.skeleton"))
    if len(files) != 3:
        pytest.skip(f"real NTU files not found in {NTU_DIR.resolve()} (a fresh clone has no shared/ beside it)")
    return files


def test_real_ntu_files(tmp_path):
    files = _real_files()
    out = tmp_path / "x" / "raw.mcap"
    import_ntu(files, out)
    raws = read_raw(out)
    assert {s: r.n_frames for s, r in raws.items()} == {"kinect1": 59, "kinect2": 59, "kinect3": 60}
    # tracking-state counts given in the data's README
    want = {"kinect1": (1331, 144), "kinect2": (1196, 279), "kinect3": (1476, 24)}
    for s, r in raws.items():
        assert (r.body_count == 1).all()
        assert ((r.state == 2).sum(), (r.state == 1).sum()) == want[s]
        assert len(np.unique(r.body_id)) == 1
        assert np.isfinite(r.positions).all()
    assert len({int(r.body_id[0, 0]) for r in raws.values()}) == 3  # one id per camera
    export(out, tmp_path / "raw.csv", "csv", ["raw"], csv_form="long")
    assert _check_csv_equals_source(tmp_path / "raw.csv", dict(zip(raws, files, strict=True))) == (59 + 59 + 60) * 25
