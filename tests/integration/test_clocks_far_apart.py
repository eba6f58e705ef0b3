"""Clocks any distance apart, end to end through the CLI (issue 14): a simulated session
written out as Azure Kinect offline-processor JSON, one file per sensor, with device clocks
30-400 s apart, imported, merged and run through ``kinlog run default``; and per-PC
recordings whose host clocks are minutes apart (no NTP), merged and run the same way. Each
must give every clock within 5 ms of the truth and the same fused result (1 cm RMS) as the
same session with its NTP-like host clocks (rerun logs on: the Azure session's viewer logs
name their joints through the joint set).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest

from kinlog.adapters.azure_json import azure_json_document
from kinlog.adapters.simulate import SimConfig, simulate
from kinlog.cli.main import main
from kinlog.io import Provenance, new_session_id, read_calibrations, read_fused
from kinlog.metrics.truth import clock_offset_error_s
from kinlog.tasks.importers import write_session

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
DEFAULT = str(REPO / "pipelines" / "default.toml")
SEED, SECONDS = 21, 30.0
REF = "kinect3"
log = logging.getLogger(__name__)
# device clocks: each camera's own, started at its power-on (relative to the reference's)
DEVICE_S = {"kinect1": 37.3, "kinect2": -123.4, "kinect3": 0.0, "kinect4": 398.1, "kinect5": -251.7}
# host clocks of PCs without NTP: minutes apart
HOST_S = {"kinect1": -95.2, "kinect2": 181.7, "kinect3": 0.0, "kinect4": 64.4, "kinect5": -302.9}
BASE_S = 1000.0  # keeps every timestamp positive


def _kinlog(*args: str) -> int:
    saved = sys.argv
    sys.argv = ["kinlog", *args]
    try:
        main()
        return 0
    except SystemExit as ex:
        return int(ex.code or 0)
    finally:
        sys.argv = saved


@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(duration_s=SECONDS, seed=SEED))


def _run(session: Path) -> None:
    assert _kinlog("run", DEFAULT, str(session)) == 0


def _azure_session(root: Path, sim, stamps: dict[str, np.ndarray]) -> Path:
    """JSON per sensor with these timestamps -> ``kinlog import azure-json`` each -> ``kinlog merge``."""
    root.mkdir(parents=True)
    parts = []
    for s, raw in sim.raws.items():
        js = root / f"{s}.json"
        js.write_text(json.dumps(azure_json_document(raw, timestamps_ns=stamps[s], source_file=f"{s}.mkv")))
        parts.append(root / f"{s}.mcap")
        assert _kinlog("import", "azure-json", str(js), "-o", str(parts[-1]), "--sensor", s) == 0
    session = root / "S"
    assert _kinlog("merge", *map(str, parts), "-o", str(session / "raw.mcap")) == 0
    return session


def _clock_errors_ms(session: Path, truth, stamps: dict[str, np.ndarray]) -> dict[str, float]:
    """Per sensor, the error of the reference time its calibration gives its frames (ms)."""
    tr = dataclasses.replace(truth, host_t_ns=stamps)
    cals = read_calibrations(session / "aligned.mcap")
    out = {s: clock_offset_error_s(tr, c, stamps[s]) * 1e3 for s, c in cals.items() if s != REF}
    log.info("clock errors ms %s: %s", session.parent.name, ", ".join(f"{s} {e:+.2f}" for s, e in sorted(out.items())))
    return out


def _fused_rms_m(a: Path, b: Path) -> float:
    fa, fb = read_fused(a / "fused.mcap")[0], read_fused(b / "fused.mcap")[0]
    assert fa.n_frames == fb.n_frames  # both on the reference's frames
    ok = fa.valid & fb.valid
    assert ok.sum() >= 0.95 * max(fa.valid.sum(), fb.valid.sum())  # the same joint-frames fused
    d = np.linalg.norm(fa.positions - fb.positions, axis=2)[ok]
    rms = float(np.sqrt(np.mean(d ** 2)))
    log.info("fused RMS difference %s vs %s: %.2f mm", a.name, b.name, rms * 1000)
    return rms


@pytest.fixture(scope="module")
def host_azure(sim, tmp_path_factory) -> tuple[Path, dict[str, np.ndarray]]:
    """The same JSON files with the simulator's NTP-like host clocks: what the others must equal."""
    stamps = {s: raw.t_ns for s, raw in sim.raws.items()}
    session = _azure_session(tmp_path_factory.mktemp("host") / "json", sim, stamps)
    _run(session)
    return session, stamps


def test_azure_json_device_clocks_minutes_apart(sim, host_azure, tmp_path) -> None:
    tr = sim.truth
    # a perfect device clock: true time plus the camera's own start
    stamps = {s: tr.true_t_ns[s] + int((BASE_S + DEVICE_S[s]) * 1e9) for s in sim.raws}
    session = _azure_session(tmp_path / "device", sim, stamps)
    _run(session)
    errors = _clock_errors_ms(session, tr, stamps)
    assert max(abs(e) for e in errors.values()) < 5.0, errors
    host_session, host_stamps = host_azure
    host_errors = _clock_errors_ms(host_session, tr, host_stamps)
    assert max(abs(e) for e in host_errors.values()) < 5.0, host_errors
    assert _fused_rms_m(session, host_session) < 0.01


def test_merge_of_per_pc_recordings_with_host_clocks_minutes_apart(sim, tmp_path) -> None:
    """One raw.mcap per PC (one sensor each), host clocks minutes apart, ``kinlog merge``d."""
    tr = sim.truth
    parts = []
    for s, raw in sim.raws.items():
        shift = int((BASE_S + HOST_S[s]) * 1e9)
        moved = dataclasses.replace(raw, t_ns=raw.t_ns + shift)
        parts.append(tmp_path / f"pc-{s}.mcap")
        prov = Provenance("capture", new_session_id(f"pc-{s}"))
        write_session(parts[-1], {s: moved}, {s: sim.infos[s]}, prov, {})
    far = tmp_path / "far"
    assert _kinlog("merge", *map(str, parts), "-o", str(far / "raw.mcap")) == 0
    _run(far)
    stamps = {s: raw.t_ns + int((BASE_S + HOST_S[s]) * 1e9) for s, raw in sim.raws.items()}
    errors = _clock_errors_ms(far, tr, stamps)
    assert max(abs(e) for e in errors.values()) < 5.0, errors
    # the same recordings, host clocks as simulated (NTP-like), as one file
    near = tmp_path / "near"
    prov = Provenance("capture", new_session_id("near"))
    write_session(near / "raw.mcap", sim.raws, sim.infos, prov, {})
    _run(near)
    assert _fused_rms_m(far, near) < 0.01
