"""Azure Kinect offline-processor JSON importer: units, axes, joint order, confidence, bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from kinlog.adapters.azure_json import read_azure_json
from kinlog.adapters.export import export
from kinlog.errors import FormatError
from kinlog.io import Recording, read_infos, read_raw
from kinlog.joints import AZURE_KINECT
from kinlog.tasks.importers import import_azure_json


def azure_doc(rng: np.random.Generator, n: int, bodies: list[int] | None = None, *, order: list[str] | None = None,
              confidence: bool = False) -> dict:
    names = order or list(AZURE_KINECT.joints)
    bodies = bodies or [1] * n
    frames = []
    for i in range(n):
        bs = []
        for b in range(bodies[i]):
            pos = np.round(rng.normal(0, 500, size=(32, 3)) + [0, 0, 2500], 3)
            body = {"body_id": b + 1, "joint_positions": pos.tolist(),
                    "joint_orientations": rng.normal(size=(32, 4)).tolist()}
            if confidence:
                body["confidence_level"] = [int(c) for c in rng.integers(0, 4, size=32)]
            bs.append(body)
        # nlohmann::json writes keys sorted, as here
        frames.append({"bodies": bs, "frame_id": i, "num_bodies": len(bs), "timestamp_usec": 200_000 + 33_333 * i})
    return {"bone_list": [list(b) for b in AZURE_KINECT.bones], "frames": frames, "joint_names": names,
            "k4abt_sdk_version": "1.1.2", "source_file": "take1.mkv"}


def write_doc(path: Path, doc: dict) -> str:
    text = json.dumps(doc, indent=4)
    path.write_text(text)
    return text


def _frame_line(text: str, k: int) -> int:
    """1-based line of the k-th frame's timestamp_usec key."""
    pos = -1
    for _ in range(k + 1):
        pos = text.index('"timestamp_usec"', pos + 1)
    return text.count("\n", 0, pos) + 1


def test_values_units_axes_and_order(tmp_path, rng):
    order = list(AZURE_KINECT.joints)
    rng.shuffle(order)  # a file may list joints in another order: re-ordered by name
    doc = azure_doc(rng, 4, [1, 2, 0, 1], order=order)
    p = tmp_path / "a.json"
    write_doc(p, doc)
    f = read_azure_json(p, "kinect2")
    raw = f.raw
    assert raw.sensor == "kinect2" and raw.joint_set is AZURE_KINECT and f.sdk_version == "1.1.2"
    assert raw.body_count.tolist() == [1, 2, 0, 1]
    np.testing.assert_array_equal(raw.device_t_ns, [(200_000 + 33_333 * i) * 1000 for i in range(4)])
    np.testing.assert_array_equal(raw.t_ns, raw.device_t_ns)
    for i, fr in enumerate(doc["frames"]):
        for b, body in enumerate(fr["bodies"]):
            src = np.array(body["joint_positions"])
            for k, name in enumerate(order):
                j = AZURE_KINECT.index(name)
                x, y, z = src[k]
                # mm -> m, Azure (x right, y down) -> kinlog (x left, y up)
                assert tuple(raw.positions[i, b, j]) == (-x / 1000.0, -y / 1000.0, z / 1000.0)
            assert (raw.state[i, b] == 2).all()  # no confidences in the file: TRACKED
            assert raw.body_id[i, b] == b + 1
    assert abs(f.info.nominal_rate_hz - 30.0) < 0.01


def test_confidence_levels(tmp_path, rng):
    doc = azure_doc(rng, 2, confidence=True)
    doc["frames"][1]["bodies"][0]["confidence_level"] = ["NONE", "LOW", "MEDIUM", "HIGH"] * 8
    p = tmp_path / "a.json"
    write_doc(p, doc)
    raw = read_azure_json(p).raw
    want = np.array([0, 1, 2, 2])[np.array(doc["frames"][0]["bodies"][0]["confidence_level"])]
    np.testing.assert_array_equal(raw.state[0, 0], want)
    np.testing.assert_array_equal(raw.state[1, 0], [0, 1, 2, 2] * 8)


def test_non_numeric_value_names_the_frame_line(tmp_path, rng):
    doc = azure_doc(rng, 5)
    doc["frames"][3]["bodies"][0]["joint_positions"][7][1] = "12.5"
    p = tmp_path / "a.json"
    text = write_doc(p, doc)
    line = _frame_line(text, 3)
    with pytest.raises(FormatError, match=rf"a.json:{line}: frame 3: joint_positions\[7\] holds a non-numeric"):
        read_azure_json(p)
    f = read_azure_json(p, skip_bad_frames=True)
    assert f.raw.n_frames == 4 and f.bad.count == 1 and f.bad.skipped[0][:2] == (3, line)


def test_unknown_joint_name(tmp_path, rng):
    doc = azure_doc(rng, 2)
    doc["joint_names"][5] = "SHOULDER_LEFTT"
    p = tmp_path / "a.json"
    write_doc(p, doc)
    with pytest.raises(FormatError, match="a.json: unknown joint name 'SHOULDER_LEFTT'"):
        read_azure_json(p)


def test_wrong_joint_count_and_num_bodies(tmp_path, rng):
    doc = azure_doc(rng, 3)
    doc["frames"][1]["bodies"][0]["joint_positions"].pop()
    doc["frames"][2]["num_bodies"] = 2
    p = tmp_path / "a.json"
    text = write_doc(p, doc)
    with pytest.raises(FormatError, match=rf":{_frame_line(text, 1)}: frame 1: joint_positions has 31 joints"):
        read_azure_json(p)
    f = read_azure_json(p, skip_bad_frames=True)
    assert f.raw.n_frames == 1 and f.bad.count == 2
    assert "num_bodies is 2 but 1 bodies follow" in f.bad.skipped[1][2]


def test_truncated_file(tmp_path, rng):
    doc = azure_doc(rng, 6)
    p = tmp_path / "a.json"
    text = write_doc(p, doc)
    cut = text.index('"timestamp_usec"', text.index('"frame_id": 4'))  # inside frame 4
    p.write_text(text[:cut])
    with pytest.raises(FormatError, match=r"a.json:\d+: invalid JSON .*truncated file"):
        read_azure_json(p)
    f = read_azure_json(p, skip_bad_frames=True)
    assert f.raw.n_frames == 4 and f.bad.count == 1
    # joint_names come after frames (sorted keys) and are lost: the SDK order is assumed
    src = np.array(doc["frames"][2]["bodies"][0]["joint_positions"])
    np.testing.assert_array_equal(f.raw.positions[2, 0], src * [-1, -1, 1] / 1000.0)


def test_not_offline_processor_json(tmp_path):
    p = tmp_path / "a.json"
    p.write_text('{"hello": 1}')
    with pytest.raises(FormatError, match='a.json:1: expected a JSON object with a "frames" list'):
        read_azure_json(p)


def test_roundtrip_import_export_csv(tmp_path, rng):
    doc = azure_doc(rng, 5, [1, 1, 2, 0, 1], confidence=True)
    p = tmp_path / "a.json"
    write_doc(p, doc)
    out = tmp_path / "raw.mcap"
    import_azure_json(p, out, sensor="kinect4")
    assert Recording(out).provenance.stage == "import"
    info = read_infos(out)["kinect4"]
    assert info.model == "azure_kinect" and info.joint_set.name == "azure_kinect" and info.source == "a.json"
    assert read_raw(out)["kinect4"].n_frames == 5
    export(out, tmp_path / "a.csv", "csv", ["raw"], csv_form="long")
    with open(tmp_path / "a.csv") as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    want = []
    conf_state = [0, 1, 2, 2]
    for fr in doc["frames"]:
        if not fr["bodies"]:
            want.append((str(fr["timestamp_usec"] * 1000), "", "", None, ""))
        for body in fr["bodies"]:
            for name, (x, y, z), c in zip(doc["joint_names"], body["joint_positions"], body["confidence_level"],
                                          strict=True):
                want.append((str(fr["timestamp_usec"] * 1000), str(body["body_id"]), name,
                             (-x / 1000.0, -y / 1000.0, z / 1000.0), str(conf_state[c])))
    assert len(rows) == len(want)
    for r, (t, bid, name, xyz, st) in zip(rows, want, strict=True):
        assert (r["time_ns"], r["body"], r["joint"], r["state"]) == (t, bid, name, st)
        if xyz is not None:
            assert (float(r["x"]), float(r["y"]), float(r["z"])) == xyz  # exact: repr round-trips


@pytest.mark.slow
def test_cli_import_azure_json(tmp_path, rng):
    import subprocess
    import sys

    doc = azure_doc(rng, 3)
    doc["frames"][1]["bodies"][0]["joint_positions"][0] = [1, 2]
    p = tmp_path / "a.json"
    write_doc(p, doc)
    out = tmp_path / "raw.mcap"
    cmd = [sys.executable, "-m", "kinlog.cli", "import", "azure-json", str(p), "-o", str(out), "--sensor", "kinect5"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 1 and "a.json:" in r.stderr and "frame 1: joint_positions[0]" in r.stderr
    r = subprocess.run(cmd + ["--skip-bad-frames"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert read_raw(out)["kinect5"].n_frames == 2 and "1 bad frames left out" in r.stdout


def test_written_document_reads_back(tmp_path, rng):
    """``azure_json_document`` is the importer's inverse: a file read, written and read again
    gives the same bodies (positions to the written 1e-4 mm) and states."""
    from kinlog.adapters.azure_json import azure_json_document

    doc = azure_doc(rng, 12, [1, 2, 0] * 4, confidence=True)
    write_doc(tmp_path / "a.json", doc)
    first = read_azure_json(tmp_path / "a.json", "kinect2").raw
    stamps = first.t_ns + 250_000_000_000  # another clock: written as given
    write_doc(tmp_path / "b.json", azure_json_document(first, timestamps_ns=stamps))
    again = read_azure_json(tmp_path / "b.json", "kinect2").raw
    assert np.array_equal(again.t_ns, stamps) and np.array_equal(again.body_count, first.body_count)
    assert np.array_equal(again.body_id, first.body_id)
    assert np.array_equal(again.state, first.state)
    assert np.nanmax(np.abs(again.positions - first.positions)) < 1e-7


def test_kinect_v2_bodies_are_written_as_their_azure_twins(tmp_path):
    """A Kinect v2 source (the simulator) becomes 32 Azure joints: each v2 joint at its twin,
    the Azure-only joints (clavicles, face) NOT_TRACKED, missing joints NOT_TRACKED."""
    from kinlog.adapters.azure_json import azure_json_document
    from kinlog.adapters.simulate import FaultConfig, SimConfig, simulate
    from kinlog.joints import KINECT_V2, V2_TO_AZURE
    from kinlog.types import TrackingState

    raw = simulate(SimConfig(duration_s=2.0, seed=3, faults=FaultConfig.from_names("noise,occlusion"))).raws["kinect1"]
    write_doc(tmp_path / "v2.json", azure_json_document(raw))
    got = read_azure_json(tmp_path / "v2.json", "kinect1").raw
    assert np.array_equal(got.t_ns, (raw.device_t_ns + 500) // 1000 * 1000)  # device clock, in microseconds
    for v2, az in V2_TO_AZURE.items():
        i, j = KINECT_V2.index(v2), AZURE_KINECT.index(az)
        seen = np.isfinite(raw.positions[:, 0, i]).all(axis=1)
        assert np.abs(got.positions[seen, 0, j] - raw.positions[seen, 0, i]).max() < 1e-7
        assert np.array_equal(got.state[seen, 0, j], raw.state[seen, 0, i])
        assert (got.state[~seen, 0, j] == TrackingState.NOT_TRACKED).all()
    extra = [AZURE_KINECT.index(n) for n in AZURE_KINECT.joints if n not in V2_TO_AZURE.values()]
    assert len(extra) == 7 and (got.state[:, 0, extra] == TrackingState.NOT_TRACKED).all()
