"""The fuzz targets: every importer and the MCAP readers of each stage's file.

Add a reader by appending a ``Target`` to ``TARGETS``: a seed builder, the call under test (the
importers through their registry, ``kinlog.cli.import_formats``) and the check of an accepted result.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from tests.fuzz.harness import Target

REPO = Path(__file__).resolve().parents[2]
NTU = REPO.parent / "shared" / "data" / "ntu" / "S001C001P002R001A024.skeleton"
NTU_NAME = "S001C001P002R001A024.skeleton"


# --- results ---------------------------------------------------------------------------------


def same(a: Any, b: Any, where: str = "result") -> None:
    """Assert two reader results are identical (NaN equal to NaN, arrays bit for bit)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, \
            f"{where}: shape/dtype {a.shape} {a.dtype} != {b.shape} {b.dtype}"
        assert a.tobytes() == b.tobytes(), f"{where}: values differ"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), \
            f"{where}: keys {list(a)} != {list(b) if isinstance(b, dict) else b}"
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), f"{where}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{where}[{i}]")
    elif hasattr(a, "__dataclass_fields__"):
        assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
        for f in a.__dataclass_fields__:
            same(getattr(a, f), getattr(b, f), f"{where}.{f}")
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        pass
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def identical(result: Any, seed_result: Any) -> None:
    """For files with checksums: a mutated file is refused or reads exactly as the original."""
    same(result, seed_result)


def plausible_raw(result: Any, _seed_result: Any) -> None:
    """For text imports (no checksum): the recording written reads back, positions possible."""
    assert result, "no sensor imported"
    for s, r in result.items():
        p = r.positions
        assert np.all(np.isnan(p) | (np.abs(p) <= 20.0)), f"{s}: impossible positions accepted"
        assert r.t_ns.dtype == np.int64 and r.t_ns.shape[0] == r.n_frames, f"{s}: timestamps"
        assert r.state.max(initial=0) <= 2, f"{s}: tracking state out of range"


# --- importers -------------------------------------------------------------------------------


def ntu_seed(_folder: Path) -> bytes:
    """The first 12 frames of a real NTU file (frame count line adjusted)."""
    lines = NTU.read_text().splitlines()
    out, i, frames = [], 1, 0
    while frames < 12:
        n_bodies = int(lines[i])
        block = [lines[i]]
        i += 1
        for _ in range(n_bodies):
            n_joints = int(lines[i + 1])
            block += lines[i: i + 2 + n_joints]
            i += 2 + n_joints
        out += block
        frames += 1
    return ("\n".join([str(frames), *out]) + "\n").encode()


def ntu_run(path: Path, folder: Path) -> Any:
    from kinlog.cli.import_formats import get
    from kinlog.io import read_raw

    get("ntu").run([path], folder / "raw.mcap")
    return read_raw(folder / "raw.mcap")


def azure_seed(_folder: Path) -> bytes:
    from kinlog.joints import AZURE_KINECT

    rng = np.random.default_rng(11)
    frames = []
    for i in range(8):
        pos = np.round(rng.normal(0, 300, size=(32, 3)) + [0, 0, 2500], 3)
        body = {"body_id": 1, "joint_positions": pos.tolist(),
                "joint_orientations": np.round(rng.normal(size=(32, 4)), 4).tolist(),
                "confidence_level": [int(c) for c in rng.integers(0, 4, size=32)]}
        frames.append({"bodies": [body], "frame_id": i, "num_bodies": 1, "timestamp_usec": 200_000 + 33_333 * i})
    doc = {"bone_list": [list(b) for b in AZURE_KINECT.bones], "frames": frames,
           "joint_names": list(AZURE_KINECT.joints), "k4abt_sdk_version": "1.1.2", "source_file": "take1.mkv"}
    return json.dumps(doc, indent=1).encode()


def azure_run(path: Path, folder: Path) -> Any:
    from kinlog.cli.import_formats import get
    from kinlog.io import read_raw

    get("azure-json").run([path], folder / "raw.mcap")
    return read_raw(folder / "raw.mcap")


def csv_seed(_folder: Path) -> bytes:
    from kinlog.joints import KINECT_V2

    rng = np.random.default_rng(12)
    rows = ["time_ns,sensor,body,joint,x,y,z,state"]
    for f in range(6):
        for s in ("kinect1", "kinect2"):
            for j in KINECT_V2.joints:
                x, y, z = np.round(rng.normal(0, 0.4, 3) + [0, 0, 2.5], 5)
                rows.append(f"{1000 + f * 33_333_333},{s},1,{j},{x},{y},{z},{int(rng.integers(0, 3))}")
    return ("\n".join(rows) + "\n").encode()


def csv_run(path: Path, folder: Path) -> Any:
    from kinlog.cli.import_formats import get
    from kinlog.io import read_raw

    get("csv").run([path], folder / "raw.mcap")
    return read_raw(folder / "raw.mcap")


# --- MCAP files of every stage -----------------------------------------------------------------


def stage_session(folder: Path) -> Path:
    """An 8 s simulated 5-sensor session run through the paper pipeline (built once)."""
    sdir = folder / "stage-session"
    if (sdir / "fused.mcap").exists():
        return sdir
    from kinlog.pipeline.config import load_pipeline
    from kinlog.pipeline.runner import run_session
    from tests.pipeline.sessions import simulated_session

    simulated_session(sdir, seed=21, seconds=8.0)
    run_session(load_pipeline(REPO / "pipelines" / "paper.toml"), sdir, rrd=False)
    return sdir


def _seed_of(name: str) -> Any:
    return lambda folder: (stage_session(folder) / name).read_bytes()


def raw_run(path: Path, _folder: Path) -> Any:
    from kinlog.io import Recording, read_infos, read_raw, read_truth

    rec = Recording(path)
    return {"raw": read_raw(rec), "infos": read_infos(rec), "truth": read_truth(rec), "prov": rec.provenance}


def clean_run(path: Path, _folder: Path) -> Any:
    from kinlog.io import Recording, read_skeletons

    rec = Recording(path)
    return {"clean": read_skeletons(rec, "clean"), "prov": rec.provenance, "summary": rec.summary_record()}


def aligned_run(path: Path, _folder: Path) -> Any:
    from kinlog.io import Recording, read_calibrations, read_skeletons

    rec = Recording(path)
    return {"aligned": read_skeletons(rec, "aligned"), "cal": read_calibrations(rec), "prov": rec.provenance}


def fused_run(path: Path, _folder: Path) -> Any:
    from kinlog.io import Recording, read_fused, read_weights

    rec = Recording(path)
    return {"fused": read_fused(rec), "weights": read_weights(rec), "prov": rec.provenance}


TARGETS: dict[str, Target] = {
    "ntu": Target("ntu", NTU_NAME, ntu_seed, ntu_run, plausible_raw, text=True),
    "azure_json": Target("azure_json", "take1.json", azure_seed, azure_run, plausible_raw, text=True),
    "csv": Target("csv", "session.csv", csv_seed, csv_run, plausible_raw, text=True),
    "mcap_raw": Target("mcap_raw", "raw.mcap", _seed_of("raw.mcap"), raw_run, identical),
    "mcap_clean": Target("mcap_clean", "clean.mcap", _seed_of("clean.mcap"), clean_run, identical),
    "mcap_aligned": Target("mcap_aligned", "aligned.mcap", _seed_of("aligned.mcap"), aligned_run, identical),
    "mcap_fused": Target("mcap_fused", "fused.mcap", _seed_of("fused.mcap"), fused_run, identical),
}


# --- mocap references (TRC, C3D) ----------------------------------------------------------------


def _mocap_skeletons() -> Any:
    from kinlog.joints import KINECT_V2

    rng = np.random.default_rng(13)
    pos = np.round(rng.normal(0, 0.4, size=(10, len(KINECT_V2.joints), 3)) + [0, 1.0, 0], 4)
    valid = rng.random(pos.shape[:2]) > 0.1
    pos[~valid] = np.nan
    return _skeletons(pos, valid)


def _skeletons(pos: np.ndarray, valid: np.ndarray) -> Any:
    from kinlog.joints import KINECT_V2
    from kinlog.types import Skeletons

    n, nj = valid.shape
    return Skeletons(sensor="mocap", t_ns=np.arange(n, dtype=np.int64) * 10_000_000, positions=pos, valid=valid,
                     reason=np.zeros((n, nj), np.uint8), state=np.full((n, nj), 2, np.uint8),
                     correction=np.zeros(n, np.uint8), body_id=np.ones(n, np.uint64), frame="mocap",
                     joint_set=KINECT_V2)


def trc_seed(_folder: Path) -> bytes:
    from kinlog.adapters.trc import trc_text

    return trc_text(_mocap_skeletons(), 100.0, units="mm", name="walk.trc").encode()


def c3d_seed(_folder: Path) -> bytes:
    from kinlog.adapters.c3dfile import c3d_bytes

    return c3d_bytes(_mocap_skeletons(), 100.0, units="mm")


def mocap_run(path: Path, folder: Path) -> Any:
    from kinlog.cli.import_formats import get
    from kinlog.io import read_reference

    out = folder / "reference.mcap"
    get(path.suffix.lstrip(".")).run([path], out)  # the importer registry (trc, c3d)
    return read_reference(out)


def plausible_reference(result: Any, _seed_result: Any) -> None:
    """For mocap imports (no checksum): what was written reads back, positions possible."""
    p = result.positions
    assert p.ndim == 3 and p.shape[1:] == (len(result.joint_set.joints), 3), "reference shape"
    assert np.all(np.isnan(p) | (np.abs(p) <= 20.0)), "impossible positions accepted"
    assert not np.any(result.valid & np.isnan(p).any(axis=2)), "a valid joint without a position"
    assert result.t_ns.dtype == np.int64 and result.t_ns.shape[0] == p.shape[0], "timestamps"
    assert np.all(np.diff(result.t_ns) > 0), "time not increasing"


TARGETS["trc"] = Target("trc", "walk.trc", trc_seed, mocap_run, plausible_reference, text=True)
TARGETS["c3d"] = Target("c3d", "walk.c3d", c3d_seed, mocap_run, plausible_reference)
