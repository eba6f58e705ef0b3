"""A small synthetic session on disk (raw with truth -> clean -> aligned -> fused), built from
the analytic walker of kinlog.testing.walker and the stage functions in memory."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from kinlog.io import McapOut, Provenance, input_record
from kinlog.joints import KINECT_V2
from kinlog.testing.walker import Walker
from kinlog.types import (
    Fault,
    RawBodies,
    RigidTransform,
    SensorInfo,
    TrackingState,
    Truth,
)

JS = KINECT_V2
SID = "test-session-0001"


def _pose(angle_deg: float, dist: float = 2.5) -> RigidTransform:
    """A camera on a circle around the walker (world z up), looking at it: sensor -> world."""
    a = np.radians(angle_deg)
    c = np.array([dist * np.cos(a), dist * np.sin(a), 1.0])
    z = -np.array([np.cos(a), np.sin(a), 0.0])  # Kinect z forward, towards the walker
    y = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    return RigidTransform(np.stack([x, y, z], axis=1), c)


def make_truth_and_raws(seed: int = 0, duration_s: float = 8.0, n_sensors: int = 3):
    rng = np.random.default_rng(seed)
    # the wobble makes strides vary a little, so clock sync has one clear peak
    w = Walker(duration_s=duration_s, stride_s=1.1, phase_wobble_rad=0.6)
    true_t = np.rint(w.times_s() * 1e9).astype(np.int64)
    world = w.body_positions()
    names = [f"kinect{i + 1}" for i in range(n_sensors)]
    angles = [60.0, -60.0, 0.0, 120.0, -120.0][:n_sensors]
    poses = {s: _pose(a) for s, a in zip(names, angles, strict=True)}
    offs = {s: 1_700_000_000_000_000_000 + i * 37_000_000 for i, s in enumerate(names)}
    drifts = dict.fromkeys(names, 0.0)
    raws, infos, faults, ffaults, tts, hosts = {}, {}, {}, {}, {}, {}
    n, nj = len(true_t), len(JS)
    for i, s in enumerate(names):
        pos = poses[s].inverse().apply(world) + rng.normal(0, 0.004, world.shape)
        state = np.full((n, nj), TrackingState.TRACKED, np.uint8)
        f = np.zeros((n, nj), np.uint16)
        if i == 0:  # spikes on the left knee and elbow
            for j in (JS.index("KneeLeft"), JS.index("ElbowLeft")):
                hit = rng.random(n) < 0.05
                pos[hit, j] += rng.normal(0, 0.4, (hit.sum(), 3))
                f[hit, j] |= np.uint16(Fault.SPIKE)
        if i == 1:  # never gives the right foot
            j = JS.index("FootRight")
            pos[:, j] = np.nan
            state[:, j] = TrackingState.NOT_TRACKED
            f[:, j] |= np.uint16(Fault.NOT_TRACKED)
        host = true_t + offs[s]
        raws[s] = RawBodies(
            sensor=s, t_ns=host, device_t_ns=true_t.copy(), body_count=np.ones(n, np.int16),
            body_id=np.full((n, 1), 100 + i, np.uint64), positions=pos[:, None], state=state[:, None], joint_set=JS)
        infos[s] = SensorInfo(sensor=s, serial=f"sim{i}")
        faults[s], ffaults[s], tts[s], hosts[s] = f, np.zeros(n, np.uint16), true_t.copy(), host
    truth = Truth(t_ns=true_t, world=world, poses=poses, clock_offset_ns=offs, clock_drift=drifts,
                  faults=faults, frame_faults=ffaults, true_t_ns=tts, host_t_ns=hosts, joint_set=JS)
    return w, truth, raws, infos


def write_session(folder: Path, seed: int = 0, *, truth: bool = True,
                  stages: tuple[str, ...] = ("clean", "align", "fuse"), n_sensors: int = 3) -> Path:
    """A session with the given stage files and the report's baseline files made from them."""
    from kinlog.pipeline.runner import run_baselines

    _write_stages(folder, seed, truth=truth, stages=stages, n_sensors=n_sensors)
    run_baselines(folder)
    return folder


def _write_stages(folder: Path, seed: int, *, truth: bool, stages: tuple[str, ...], n_sensors: int) -> Path:
    import kinlog.stages.align as align_mod
    import kinlog.stages.clean as clean_mod
    import kinlog.stages.fuse as fuse_mod

    folder.mkdir(parents=True, exist_ok=True)
    _, tr, raws, infos = make_truth_and_raws(seed, n_sensors=n_sensors)
    raw_p = folder / "raw.mcap"
    with McapOut(raw_p, Provenance("simulate", SID)) as out:
        for s, r in raws.items():
            out.write_raw(r, infos[s])
        if truth:
            out.write_truth(tr)
    if "clean" not in stages:
        return folder
    cp = clean_mod.CleanParams()
    cleaned = clean_mod.clean_session(raws, cp)
    clean_p = folder / "clean.mcap"
    prov = Provenance("clean", SID, dataclasses.asdict(cp), "test", (input_record(raw_p, "simulate"),))
    with McapOut(clean_p, prov) as out:
        for r in cleaned.values():
            out.write_skeletons("clean", r.skeletons)
    if "align" not in stages:
        return folder
    ap = align_mod.AlignParams()
    al = align_mod.align_session({s: r.skeletons for s, r in cleaned.items()}, ap)
    al_p = folder / "aligned.mcap"
    prov = Provenance("align", SID, dataclasses.asdict(ap), "test", (input_record(clean_p, "clean"),))
    with McapOut(al_p, prov) as out:
        t0 = int(al.aligned[al.reference].t_ns[0])
        for sk in al.aligned.values():
            out.write_skeletons("aligned", sk)
        for cal in al.calibrations.values():
            out.write_calibration(cal, t0)
    if "fuse" not in stages:
        return folder
    fp = fuse_mod.FuseParams()
    fr = fuse_mod.fuse(al.aligned, fp)
    with McapOut(folder / "fused.mcap", Provenance("fuse", SID, dataclasses.asdict(fp), "test",
                                                   (input_record(al_p, "align"),))) as out:
        out.write_fused(fr.fused, fr.method, fr.n_sensors)
        out.write_weights(fr.weights)
    return folder


@pytest.fixture(scope="session")
def session_dir(tmp_path_factory) -> Path:
    return write_session(tmp_path_factory.mktemp("sess") / "s1")
