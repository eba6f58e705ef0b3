"""Tiny stand-in task functions for the runner and batch tests (picklable: module level).

Each fake copies its input's first channel through, writes provenance the way the real tasks
do (session id from the input, ``inputs`` via ``input_record``, ``params`` = ``asdict``), and
optionally an ``.rrd`` placeholder. A ``FAIL`` file in the session folder makes the clean task
raise a StageError, a ``BUG`` file a plain RuntimeError.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import StageError
from kinlog.io import McapOut, Provenance, Recording, input_record, sha256_file
from kinlog.params import Interval, OneOf, Params, param
from kinlog.types import Skeletons


@dataclass(frozen=True)
class Inner:
    radius_m: float = 1.0
    on: bool = True


@dataclass(frozen=True)
class FakeParams(Params):
    k: int = param(4, Interval(int, 1, None))
    scale: float = 1.0
    mode: str = param("a", OneOf("a", "b"))
    pair: tuple[float, float] = (0.0, 1.0)
    inner: Inner = field(default_factory=Inner)


CLASSES = {"clean": FakeParams, "align": FakeParams, "fuse": FakeParams}
PREV = {"clean": "simulate", "align": "clean", "fuse": "align"}


def _write(stage: str, inp: Path, out: Path, params: Any, rrd_path: Path | None, pipeline: str,
           extra: Path | None = None) -> dict:
    inp, out = Path(inp), Path(out)
    if stage == "clean" and (inp.parent / "FAIL").exists():
        raise StageError(f"{inp}: fake clean refuses this session")
    if stage == "clean" and (inp.parent / "BUG").exists():
        raise RuntimeError("fake bug")
    sid = Recording(inp).provenance.session_id
    inputs = (input_record(inp, PREV[stage]),) + ((input_record(Path(extra), "align"),) if extra else ())
    prov = Provenance(stage, sid, dataclasses.asdict(params), pipeline, inputs)
    n = 3
    sk = Skeletons.from_positions("kinect1", np.arange(n, dtype=np.int64), np.zeros((n, 25, 3)), "kinect1")
    with McapOut(out, prov) as w:
        w.write_skeletons("clean" if stage == "clean" else "aligned", sk)
    if rrd_path is not None:
        Path(rrd_path).write_bytes(b"fake rrd")
    return {"stage": stage, "n": n}


def fake_clean(inp, out, params, *, rrd_path=None, pipeline="", cross_view_path=None):
    return _write("clean", inp, out, params, rrd_path, pipeline, cross_view_path)


def fake_align(inp, out, params, *, rrd_path=None, pipeline=""):
    return _write("align", inp, out, params, rrd_path, pipeline)


def fake_realign(inp, out, params, *, calibrations_path, rrd_path=None, pipeline=""):
    return _write("align", inp, out, params, rrd_path, pipeline, calibrations_path)


def fake_fuse(inp, out, params, *, rrd_path=None, pipeline=""):
    return _write("fuse", inp, out, params, rrd_path, pipeline)


def fake_report(session_dir, options, *, rrd=True, pipeline=""):
    """A report.json whose numbers depend only on the raw file's bytes (deterministic)."""
    sdir = Path(session_dir)
    h = int(sha256_file(sdir / "raw.mcap")[:8], 16)
    methods = {}
    for i, m in enumerate(("RO+AF", "RO+AWF", "kinlog")):
        base = 0.01 * (1 + (h >> (4 * i)) % 7)
        methods[m] = {
            "bone_length_std_m": {"A-B": base, "B-C": 2 * base, "C-D": None},
            "knee_angle_std_deg": 10 * base, "step_width_std_m": base / 2,
            "joint_rmse_m": base, "loo_rmse_m": 1.5 * base, "coverage": 0.9,
        }
    (sdir / "report.json").write_text(json.dumps({"methods": methods}))
    if rrd:
        (sdir / "report.rrd").write_bytes(b"fake rrd")
    return {"methods": len(methods)}


TASKS = {"clean": fake_clean, "align": fake_align, "fuse": fake_fuse, "report": fake_report, "realign": fake_realign}


def make_session(folder: Path, seed: int, n: int = 20) -> Path:
    """A session folder with a small random raw.mcap."""
    from kinlog.io import new_session_id
    from tests.conftest import make_raw

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    with McapOut(folder / "raw.mcap", Provenance("simulate", new_session_id(f"fake-{seed}"))) as w:
        w.write_raw(make_raw("kinect1", n, rng))
    return folder
