"""``run_simulate``: simulate a session and write it as a capture adapter would (raw.mcap)."""

from __future__ import annotations

import logging
from contextlib import ExitStack
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.adapters.simulate import SimConfig, SimResult, session_key, simulate_chunks
from kinlog.errors import OutputError, ParameterError
from kinlog.io import McapOut, Provenance, new_session_id
from kinlog.types import Fault, FrameFault

_log = logging.getLogger(__name__)


CHUNK_S = 120.0  # seconds of session simulated and written at once (sessions up to this: one chunk)


def fault_counts(result: SimResult) -> dict[str, dict[str, Any]]:
    """Per sensor: frames, joint-frame counts per Fault flag, frame counts per FrameFault flag."""
    return _FaultCounts().add(result).summary()


class _FaultCounts:
    """``fault_counts`` summed over the chunks of a session."""

    def __init__(self) -> None:
        self._frames: dict[str, int] = {}
        self._joint: dict[str, dict[str, int]] = {}
        self._frame: dict[str, dict[str, int]] = {}
        self._gross: dict[str, list[int]] = {}

    def add(self, result: SimResult) -> _FaultCounts:
        for s, raw in result.raws.items():
            f = result.truth.faults[s]
            ff = result.truth.frame_faults[s]
            self._frames[s] = self._frames.get(s, 0) + raw.n_frames
            jc, fc = self._joint.setdefault(s, {}), self._frame.setdefault(s, {})
            for m in Fault:
                if m and m.name:
                    jc[m.name] = jc.get(m.name, 0) + int(((f & np.uint16(m)) != 0).sum())
            for fm in FrameFault:
                if fm and fm.name:
                    fc[fm.name] = fc.get(fm.name, 0) + int(((ff & np.uint16(fm)) != 0).sum())
            g = self._gross.setdefault(s, [0, 0])
            g[0] += int(((f & np.uint16(Fault.GROSS)) != 0).sum())
            g[1] += int(f.size)
        return self

    def summary(self) -> dict[str, dict[str, Any]]:
        return {s: {"frames": self._frames[s], "joint_faults": self._joint[s], "frame_faults": self._frame[s],
                    # the mean of a bool array is its count over its size, as one float division
                    "gross_fraction": self._gross[s][0] / self._gross[s][1] if self._gross[s][1] else 0.0}
                for s in self._frames}


def run_simulate(config: SimConfig, output_path: str | Path, *, rrd_path: str | Path | None = None,
                 joint_set: str = "kinect_v2", chunk_s: float = CHUNK_S) -> dict[str, Any]:
    """Simulate ``config`` and write ``output_path`` (raw channels + /truth); optionally an .rrd.

    ``joint_set``: ``kinect_v2`` (the simulator's body) or ``azure_kinect`` (the same session in
    Azure Kinect's 32 joints, ``kinlog.adapters.simulate.azure``). The session is simulated
    and written ``chunk_s`` seconds at a time (0: at once), so memory does not grow with its
    length; the messages do not depend on ``chunk_s`` (``simulate_chunks``).

    Returns the summary dict (also stored in the file's ``kinlog.summary`` metadata).
    Raises OutputError if ``output_path`` exists (raw recordings are never overwritten),
    ParameterError for impossible parameters.
    """
    out_path = Path(output_path)
    if out_path.exists():
        raise OutputError(f"{out_path}: already exists; a raw recording is never overwritten (choose another path)")
    if joint_set not in ("kinect_v2", "azure_kinect"):
        raise ParameterError(f"--joint-set {joint_set!r}: expected kinect_v2 or azure_kinect")
    key = session_key(config) + (":azure_kinect" if joint_set == "azure_kinect" else "")
    session = new_session_id(key)
    params = asdict(config) | ({"joint_set": joint_set} if joint_set != "kinect_v2" else {})
    prov = Provenance("simulate", session, params=params)
    counts = _FaultCounts()
    with McapOut(out_path, prov) as out, ExitStack() as stack:
        log = None
        for k, chunk in enumerate(simulate_chunks(config, chunk_s)):
            if joint_set == "azure_kinect":
                from kinlog.adapters.simulate.azure import as_azure

                chunk = as_azure(chunk)
            if k == 0 and rrd_path is not None:
                from kinlog.viz.simulate import SimulationLog, session_of

                log = stack.enter_context(SimulationLog(rrd_path, session, session_of(out_path, session, chunk)))
            _write_chunk(out, chunk, first=k == 0)
            counts.add(chunk)
            if log is not None:
                log.add(chunk)
        summary: dict[str, Any] = {
            "session_id": session,
            "reference": config.rig.reference_name,
            "sensors": [p.name for p in config.rig.sensors],
            "duration_s": config.duration_s,
            "rate_hz": config.rate_hz,
            "seed": config.seed,
            "joint_set": joint_set,
            "faults_enabled": list(config.faults.enabled()),
            "per_sensor": counts.summary(),
        }
        for name, v in summary.items():
            out.add_summary(name, v)
    _log.info("wrote %s (%d sensors, %.1f s)", out_path, len(config.rig.sensors), config.duration_s)
    if rrd_path is not None:
        summary["rrd"] = str(rrd_path)
    summary["path"] = str(out_path)
    return summary


def _write_chunk(out: McapOut, chunk: SimResult, *, first: bool) -> None:
    """One chunk's raw series and truth (sensor infos and true poses with the first chunk)."""
    for s, raw in chunk.raws.items():
        out.write_raw(raw, chunk.infos[s] if first else None)
    out.write_truth(chunk.truth if first else replace(chunk.truth, poses={}))
