"""The simulator in time chunks: the same session as a whole-session simulation, in bounded arrays.

``simulate_chunks`` draws every random number of the whole-session simulation in the same
order (a first pass positions a generator at each per-frame array), so concatenated chunks
must equal ``simulate`` bit for bit, and ``run_simulate`` must write the same messages
whatever its ``chunk_s``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinlog.adapters.simulate import FaultConfig, RigConfig, SimConfig, simulate, simulate_chunks
from kinlog.adapters.simulate.body import Walker
from kinlog.adapters.simulate.sim import SimResult
from kinlog.io import Recording, read_raw, read_truth
from kinlog.tasks.simulate import run_simulate

RAW_FIELDS = ("t_ns", "device_t_ns", "body_count", "body_id", "positions", "state")
TRUTH_FIELDS = ("faults", "frame_faults", "true_t_ns", "host_t_ns")


def _arrays(r: SimResult) -> dict[str, np.ndarray]:
    out = {"truth.t_ns": r.truth.t_ns, "truth.world": r.truth.world}
    for s, raw in r.raws.items():
        out |= {f"{s}.raw.{f}": getattr(raw, f) for f in RAW_FIELDS}
        out |= {f"{s}.truth.{f}": getattr(r.truth, f)[s] for f in TRUTH_FIELDS}
        out |= {f"{s}.sensor_truth": r.sensor_truth[s], f"{s}.slot": r.subject_slot[s]}
    return out


def _concatenated(chunks: list[SimResult]) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {}
    for c in chunks:
        for k, v in _arrays(c).items():
            parts.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in parts.items()}


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # NaN == NaN here, bit for bit otherwise


CONFIGS = {
    "all faults": SimConfig(duration_s=40.0, seed=3),
    # a passer-by every few seconds: episodes and their body slots cross chunk boundaries
    "busy": SimConfig(duration_s=30.0, seed=8, faults=FaultConfig(second_person_rate_per_min=12.0,
                                                                  body_lost_rate_per_s=0.3)),
    "some faults off": SimConfig(duration_s=25.0, seed=5, rig=RigConfig.paper(3),
                                 faults=FaultConfig.from_names("all,-drops,-occlusion")),
}


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("chunk_s", [10.0, 1.3])
def test_chunks_concatenate_to_the_whole_session(name: str, chunk_s: float) -> None:
    cfg = CONFIGS[name]
    whole = simulate(cfg)
    chunks = list(simulate_chunks(cfg, chunk_s))
    frames = int(np.ceil(chunk_s * cfg.rate_hz))
    assert len(chunks) == int(np.ceil(cfg.n_frames / frames))
    _assert_same(_arrays(whole), _concatenated(chunks))
    if name == "busy":  # passers-by and lost bodies are there, so their episodes cross chunks
        counts = np.concatenate([c.raws[s].body_count for c in chunks for s in c.raws])
        assert (counts == 2).any() and (counts == 0).any()


def test_chunk_arrays_are_bounded_by_the_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every per-frame array of the first pass and of the chunks is at most one chunk long:
    the walker (the start of every per-frame computation) is never asked for more frames."""
    asked: list[int] = []
    joints = Walker.joints

    def counting(self: Walker, t_s: np.ndarray) -> np.ndarray:
        asked.append(len(t_s))
        return joints(self, t_s)

    monkeypatch.setattr(Walker, "joints", counting)
    cfg = SimConfig(duration_s=60.0, seed=2)
    frames = 150  # 5 s at 30 Hz
    n_chunks = 0
    for c in simulate_chunks(cfg, 5.0):
        n_chunks += 1
        for k, v in _arrays(c).items():
            assert v.shape[0] <= frames + 1, k  # the truth grid's last chunk has one frame more
    assert n_chunks == 12
    assert max(asked) <= frames + 1
    assert sum(asked) >= 2 * 5 * cfg.n_frames  # each sensor's frames: once in the first pass, once drawn


def _messages(path: Path) -> dict[str, list[bytes]]:
    rec = Recording(path)
    return rec.raw_messages(list(rec.channels))


def test_run_simulate_writes_the_same_messages_in_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = SimConfig(duration_s=20.0, seed=4)
    whole = run_simulate(cfg, tmp_path / "whole" / "raw.mcap", chunk_s=0.0)
    sizes: list[int] = []
    from kinlog.io import McapOut

    write_raw = McapOut.write_raw

    def counting(self: McapOut, raw, info=None):  # type: ignore[no-untyped-def]
        sizes.append(raw.n_frames)
        return write_raw(self, raw, info)

    monkeypatch.setattr(McapOut, "write_raw", counting)
    chunked = run_simulate(cfg, tmp_path / "chunked" / "raw.mcap", chunk_s=3.0)
    assert len(sizes) == 5 * 7 and max(sizes) <= 90  # 7 chunks of <= 3 s per sensor
    assert {k: v for k, v in whole.items() if k != "path"} == {k: v for k, v in chunked.items() if k != "path"}
    a, b = _messages(tmp_path / "whole" / "raw.mcap"), _messages(tmp_path / "chunked" / "raw.mcap")
    assert a.keys() == b.keys()
    for topic in a:
        assert a[topic] == b[topic], topic
    ra, rb = read_raw(tmp_path / "whole" / "raw.mcap"), read_raw(tmp_path / "chunked" / "raw.mcap")
    for s in ra:
        np.testing.assert_array_equal(ra[s].t_ns, rb[s].t_ns)  # log times = host times
        np.testing.assert_array_equal(ra[s].positions, rb[s].positions)
    ta, tb = read_truth(tmp_path / "whole" / "raw.mcap"), read_truth(tmp_path / "chunked" / "raw.mcap")
    assert ta is not None and tb is not None
    np.testing.assert_array_equal(ta.world, tb.world)
    assert ta.poses.keys() == tb.poses.keys() == set(ra)


def _rrd_rows(path: Path) -> dict[str, object]:
    """entity -> its temporal rows (sorted, row ids left out) and its static components."""
    import json

    from rerun.chunk import RrdReader

    temporal: dict[str, list[str]] = {}
    static: dict[tuple[str, str], object] = {}
    for c in RrdReader(path).stream():
        for row in c.to_record_batch().to_pylist():
            row.pop("rerun.controls.RowId", None)
            if c.is_static:
                static |= {(c.entity_path, k): v for k, v in row.items()}
            else:
                temporal.setdefault(c.entity_path, []).append(json.dumps(row, sort_keys=True, default=str))
    return {"temporal": {k: sorted(v) for k, v in temporal.items()}, "static": static}


def test_rrd_written_in_chunks_holds_the_same_rows(tmp_path: Path) -> None:
    cfg = SimConfig(duration_s=10.0, seed=6)
    paths = {}
    for name, chunk_s in (("whole", 0.0), ("chunked", 3.0)):
        folder = tmp_path / name / "S"  # the same folder name: the recording is named after it
        run_simulate(cfg, folder / "raw.mcap", rrd_path=folder / "raw.rrd", chunk_s=chunk_s)
        paths[name] = folder / "raw.rrd"
    whole, chunked = _rrd_rows(paths["whole"]), _rrd_rows(paths["chunked"])
    assert whole["temporal"].keys() == chunked["temporal"].keys()
    assert "/raw/kinect1/joints" in whole["temporal"] and "/truth/world/skeleton" in whole["temporal"]
    for entity, rows in whole["temporal"].items():
        assert rows == chunked["temporal"][entity], entity
    assert whole["static"] == chunked["static"]
