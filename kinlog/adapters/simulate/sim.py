"""``simulate(config) -> SimResult``: a multi-Kinect treadmill session with its ground truth.

Per sensor, in this order (each step switchable in ``FaultConfig``):
1. truth at the sensor's capture instants (its own phase; the reference has phase 0), in the
   sensor frame;
2. measurement error: a constant per-joint bias plus AR(1) Gaussian noise whose sigma grows
   with distance and for joints seen edge-on, larger along the depth axis;
3. self-occlusion (geometric): hidden joints become INFERRED (sometimes still TRACKED) and,
   per hidden run, drift towards the sensor or snap onto the other limb's joint, or are not
   given at all; joints outside the field of view are not given;
4. gross spikes;
5. relabelling: leg swaps (side views), whole-body mirroring (sensors behind the subject);
6. lost bodies, a second person walking past (who also hides the subject's joints behind
   them, or the whole body when more than half of it is covered), dropped frames;
7. clocks: regular device timestamps, host timestamps with offset, drift and jitter.

Labels (``Truth.faults``, ``Truth.frame_faults``) follow the reported joint labels of each
kept raw frame. ``Fault.GROSS`` marks joint-frames farther than ``gross_threshold_m`` from the
true place of the joint they are labelled as, after undoing LEG_SWAP / MIRRORED relabelling:
the outliers a cleaner must reject (see ``labels.py``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from kinlog.adapters.simulate import faults as fm
from kinlog.adapters.simulate.body import N_JOINTS, J, Walker, make_walker
from kinlog.adapters.simulate.config import FaultConfig, SensorPlacement, SimConfig
from kinlog.adapters.simulate.rig import facing_angle_deg, in_view, rig_poses
from kinlog.joints import KINECT_V2
from kinlog.types import (
    Fault,
    FrameFault,
    RawBodies,
    RigidTransform,
    SensorInfo,
    TrackingState,
    Truth,
)

KINECT_ID_BASE = 72057594037927936  # Kinect v2 tracking ids are large 64-bit numbers
MIRROR = KINECT_V2.mirror
LEG_MIRROR = KINECT_V2.leg_mirror
LEG_JOINTS = np.nonzero(np.arange(N_JOINTS) != LEG_MIRROR)[0]
HAS_TWIN = np.arange(N_JOINTS) != MIRROR
F_DRIFT, F_SNAP, F_SPIKE, F_SWAP, F_MIRROR, F_NT, F_GROSS = (
    np.uint16(f) for f in (Fault.OCCLUDED_DRIFT, Fault.OCCLUDED_SNAP, Fault.SPIKE, Fault.LEG_SWAP,
                           Fault.MIRRORED, Fault.NOT_TRACKED, Fault.GROSS))


@dataclass(frozen=True, eq=False)
class SimResult:
    """What ``simulate`` returns.

    Attributes:
        raws: sensor -> RawBodies, positions in that sensor's frame, host timestamps.
        infos: sensor -> SensorInfo (with the true pose as ``known_pose``).
        truth: the ground truth (world joints, poses, clocks, fault labels per raw frame).
        reference: the reference sensor name.
        sensor_truth: sensor -> float64 (n_raw_frames, 25, 3), the true joints (true labels)
            at each kept raw frame's capture instant, in that sensor's frame (exact; the
            ``Truth`` file only holds world joints on the reference timeline).
        subject_slot: sensor -> int8 (n_raw_frames,), the body slot holding the subject in
            each raw frame, -1 where the subject is absent (BODY_LOST).
        config: the configuration used.
    """

    raws: dict[str, RawBodies]
    infos: dict[str, SensorInfo]
    truth: Truth
    reference: str
    sensor_truth: dict[str, np.ndarray]
    subject_slot: dict[str, np.ndarray]
    config: SimConfig


def session_key(config: SimConfig) -> str:
    """A stable text key of a configuration (seeds the session id)."""
    return "simulate:" + json.dumps(asdict(config), sort_keys=True, default=list)


def _passers_by(config: SimConfig, rng: np.random.Generator) -> list[tuple[int, int, Walker, bool]]:
    """Second-person episodes on the truth frame grid: (start, stop, walker, listed first)."""
    fc = config.faults
    if not fc.second_person:
        return []
    out = []
    eps = fm.episodes(rng, config.n_frames, config.rate_hz, fc.second_person_rate_per_min / 60.0,
                      fc.second_person_duration_s)
    for a, b in eps:
        height = rng.uniform(1.55, 1.90)
        speed = rng.uniform(0.9, 1.3)
        heading = rng.uniform(0, 2 * math.pi)
        closest = rng.uniform(0.9, 1.5)
        t_mid = 0.5 * (a + b) / config.rate_hz
        d = np.array([math.cos(heading), 0.0, -math.sin(heading)])  # rot_y(heading) @ +x
        nrm = np.array([d[2], 0.0, -d[0]])
        origin = closest * nrm - speed * t_mid * d
        sub = replace(config.subject, height_m=height, speed_mps=speed, cadence_spm=None, wander_m=0.0)
        w = make_walker(sub, rng, config.duration_s, heading_rad=heading, origin=tuple(origin), travel_mps=speed)
        out.append((a, b, w, bool(rng.random() < 0.3)))
    return out


def _clock(fc: FaultConfig, rng: np.random.Generator) -> tuple[int, float, float]:
    """(offset ns, drift s/s, jitter sigma ns) of one host clock."""
    if not fc.clock:
        return 0, 0.0, 0.0
    # offsets positive so host timestamps stay >= 0 (MCAP log times are unsigned)
    jitter = fc.clock_jitter_ms * 1e6
    offset = int(round(rng.uniform(0.0, fc.clock_offset_max_ms) * 1e6 + 5 * jitter + 1e6))
    drift = float(rng.uniform(-fc.clock_drift_ppm, fc.clock_drift_ppm) * 1e-6)
    return offset, drift, jitter


def _measure(
    config: SimConfig, place: SensorPlacement, pose: RigidTransform, walker: Walker,
    true_t_ns: np.ndarray, rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Subject as one sensor reports it, before frame-level faults.

    Returns (reported cam positions (n, 25, 3), state uint8 (n, 25), faults uint16 (n, 25),
    true cam positions (n, 25, 3) with true labels, true world positions (n, 25, 3)).
    """
    fc = config.faults
    n = true_t_ns.shape[0]
    world = walker.joints(true_t_ns * 1e-9)
    inv = pose.inverse()
    cam_true = inv.apply(world)
    c = pose.translation
    meas = cam_true.copy()
    state = np.full((n, N_JOINTS), TrackingState.TRACKED, dtype=np.uint8)
    flags = np.zeros((n, N_JOINTS), dtype=np.uint16)
    dt = 1.0 / config.rate_hz
    # draw every random stream unconditionally so switching one fault off leaves the others
    # unchanged for the same seed
    bias = rng.standard_normal((N_JOINTS, 3)) * fc.bias_sigma_m
    rho = math.exp(-dt / fc.noise_tau_s) if fc.noise_tau_s > 0 else 0.0
    unit = fm.ar1_noise(rng, (n, N_JOINTS, 3), rho)
    shared = fm.ar1_noise(rng, (n, len(fm.NOISE_GROUPS), 3), rho)[:, fm.noise_group()]
    cshare = fc.noise_shared_fraction
    unit = math.sqrt(1.0 - cshare) * unit + math.sqrt(cshare) * shared
    if fc.noise:
        dist = np.linalg.norm(cam_true, axis=-1)
        sigma = (fc.noise_sigma_m * fm.joint_noise_scale()[None]
                 * (dist / fc.noise_ref_distance_m) ** fc.noise_distance_exponent
                 * (1.0 + fc.noise_edge_gain * fm.edge_on(c, world)))
        unit[..., 2] *= fc.noise_depth_factor  # Kinect error is largest along the depth axis
        noise = unit * sigma[..., None]
    else:
        noise = np.zeros_like(unit)
    if fc.bias:
        meas += bias[None]
    meas += noise
    # -- self-occlusion -------------------------------------------------------------------
    r_kind = rng.random(n * N_JOINTS)  # per-run draws, indexed by run number
    r_scale = rng.uniform(0.0, 1.0, n * N_JOINTS)
    r_state = rng.random(n * N_JOINTS)
    r_off = rng.standard_normal((n * N_JOINTS, 3)) * 0.02
    missing = ~in_view(cam_true, config.rig)
    if fc.occlusion:
        drift_scale, may_snap = fm.occlusion_tables()
        hidden = fm.hidden_mask(c, world, walker.subject.height_m, fc.occlusion_margin_m,
                                np.nonzero(drift_scale > 0)[0]) & ~missing
        col, start, stop = fm.runs(hidden)
        # long occlusions are several episodes: Kinect re-guesses a hidden joint every so often
        col, start, stop = fm.split_runs(rng, col, start, stop, fc.occlusion_episode_s * config.rate_hz)
        m = min(col.size, r_kind.size)
        col, start, stop = col[:m], start[:m], stop[:m]
        k = np.arange(m)
        snap = (r_kind[k] < fc.snap_probability) & may_snap[col]
        lost = (~snap) & (r_kind[k] > 1.0 - fc.not_tracked_probability)
        tracked = r_state[k] < fc.inferred_reported_tracked
        toward = c - world  # towards the sensor: the visible side of the body
        toward[..., 1] = 0.0
        toward /= np.maximum(np.linalg.norm(toward, axis=-1, keepdims=True), 1e-9)
        toward_cam = toward @ pose.rotation  # world direction -> camera frame (R^T v)
        for i in range(m):
            j, a, b = int(col[i]), int(start[i]), int(stop[i])
            if lost[i]:
                missing[a:b, j] = True
                continue
            if snap[i]:
                meas[a:b, j] = cam_true[a:b, MIRROR[j]] + noise[a:b, j] + r_off[i]
                flags[a:b, j] |= F_SNAP
            else:
                size = r_scale[i] * fc.drift_max_m * drift_scale[j]
                ramp = 1.0 - np.exp(-(np.arange(b - a) + 1) * dt / fc.drift_tau_s)
                meas[a:b, j] += (size * ramp)[:, None] * toward_cam[a:b, j]
                flags[a:b, j] |= F_DRIFT
            if not tracked[i]:
                state[a:b, j] = TrackingState.INFERRED
    # -- spikes ---------------------------------------------------------------------------
    spike_draw = rng.random((n, N_JOINTS))
    spike_dir = rng.standard_normal((n, N_JOINTS, 3))
    spike_len = rng.uniform(*fc.spike_size_m, (n, N_JOINTS))
    spike_state = rng.random((n, N_JOINTS))
    if fc.spikes:
        sp = (spike_draw < fc.spike_rate) & ~missing
        u = spike_dir[sp] / np.linalg.norm(spike_dir[sp], axis=-1, keepdims=True)
        vec = u * spike_len[sp][:, None]
        # a spike is gross by construction: it never lands within the threshold of the truth
        err = meas[sp] + vec - cam_true[sp]
        short = np.linalg.norm(err, axis=-1) < fc.gross_threshold_m + 0.01
        vec[short] += u[short] * (fc.gross_threshold_m + 0.05)
        meas[sp] += vec
        flags[sp] |= F_SPIKE
        st = state[sp]
        st[spike_state[sp] >= fc.spike_reported_tracked] = TrackingState.INFERRED
        state[sp] = st
    # -- not given / gross label --------------------------------------------------------------
    meas[missing] = np.nan
    state[missing] = TrackingState.NOT_TRACKED
    flags[missing] = F_NT
    err = np.linalg.norm(meas - cam_true, axis=-1)
    gross = np.isfinite(err) & (err > fc.gross_threshold_m)
    # a snap that lands within the threshold (the limbs were close) is only an inferred joint
    small_snap = ((flags & F_SNAP) != 0) & ~gross
    flags[small_snap] = (flags[small_snap] & ~F_SNAP) | F_DRIFT
    flags[gross] |= F_GROSS
    return meas, state, flags, cam_true, world


def simulate(config: SimConfig | None = None) -> SimResult:
    """Simulate one session. Deterministic for a given ``config`` (including its seed).

    Raises ParameterError (from the config classes) for impossible parameters.
    """
    config = config or SimConfig()
    fc = config.faults
    rig = config.rig
    n = config.n_frames
    period = 1e9 / config.rate_hz
    ref = rig.reference_name
    ss = np.random.SeedSequence(config.seed)
    # children: 0 subject, 1 second person, 2.. one per sensor (stable when sensors are added)
    kids = ss.spawn(2 + len(rig.sensors))
    walker = make_walker(config.subject, np.random.default_rng(kids[0]), config.duration_s)
    passers = _passers_by(config, np.random.default_rng(kids[1]))
    poses = rig_poses(rig)
    k = np.arange(n)
    truth_t = np.round(k * period).astype(np.int64)

    raws: dict[str, RawBodies] = {}
    infos: dict[str, SensorInfo] = {}
    faults: dict[str, np.ndarray] = {}
    frame_faults: dict[str, np.ndarray] = {}
    true_ts: dict[str, np.ndarray] = {}
    host_ts: dict[str, np.ndarray] = {}
    offsets: dict[str, int] = {}
    drifts: dict[str, float] = {}
    sensor_truth: dict[str, np.ndarray] = {}
    slots: dict[str, np.ndarray] = {}
    for si, place in enumerate(rig.sensors):
        s = place.name
        rng = np.random.default_rng(kids[2 + si])
        pose = poses[s]
        phase = 0 if s == ref else int(rng.integers(0, int(period)))
        true_t = truth_t + phase
        meas, state, flags, cam_true, world = _measure(config, place, pose, walker, true_t, rng)
        fflags = np.zeros(n, dtype=np.uint16)
        # -- a passer-by hides the subject's joints behind them (pure geometry, no draws) --------
        passer_world = [pw.joints(true_t[a:b] * 1e-9) for a, b, pw, _ in passers]
        passer_lost = np.zeros(n, dtype=bool)
        for (a, b, pw, _), pwj in zip(passers, passer_world, strict=True):
            hid = fm.hidden_by_other(pose.translation, world[a:b], pwj, pw.subject.height_m, fc.occlusion_margin_m)
            # mostly covered: Kinect loses the body; partly: the covered joints are not given
            gone = hid.mean(axis=1) > 0.5
            passer_lost[a:b] = gone
            hid[gone] = False
            sub = (slice(a, b),)
            m_, s_, f_ = meas[sub], state[sub], flags[sub]
            m_[hid] = np.nan
            s_[hid] = TrackingState.NOT_TRACKED
            f_[hid] = F_NT
        # -- relabelling ------------------------------------------------------------------
        edge = float(np.mean(fm.edge_on(pose.translation, world, np.array([J["SpineBase"]]))))
        swap_eps = fm.episodes(rng, n, config.rate_hz, fc.leg_swap_rate_per_s * edge, fc.leg_swap_duration_s)
        if fc.leg_swap and edge >= fc.leg_swap_min_edge_on:
            swap = fm.mask_from(swap_eps, n)
            meas[swap] = meas[swap][:, LEG_MIRROR]
            state[swap] = state[swap][:, LEG_MIRROR]
            flags[swap] = flags[swap][:, LEG_MIRROR]
            flags[np.ix_(swap, LEG_JOINTS)] |= F_SWAP
        mirrored = fc.mirror and facing_angle_deg(place) > fc.mirror_min_azimuth_deg
        if mirrored:  # Kinect assumes the body faces it: left/right exchanged all along
            meas, state, flags = meas[:, MIRROR], state[:, MIRROR], flags[:, MIRROR] | F_MIRROR
        # -- lost bodies, second person, drops ------------------------------------------------
        lost_eps = fm.episodes(rng, n, config.rate_hz, fc.body_lost_rate_per_s, fc.body_lost_duration_s)
        lost = fm.mask_from(lost_eps, n) if fc.body_lost else np.zeros(n, dtype=bool)
        lost |= passer_lost
        fflags[lost] |= np.uint16(FrameFault.BODY_LOST)
        flags[lost] = F_NT | (F_MIRROR if mirrored else np.uint16(0))
        # a new tracking id after every lost episode, as the Kinect SDK does
        sub_id = KINECT_ID_BASE + 1 + np.cumsum(np.concatenate([[0], (lost[1:] & ~lost[:-1])]))
        second = np.full((n, N_JOINTS, 3), np.nan)
        second_on = np.zeros(n, dtype=bool)
        second_first = np.zeros(n, dtype=bool)
        second_id = np.zeros(n, dtype=np.uint64)
        for e, ((a, b, _pw, first), pwj) in enumerate(zip(passers, passer_world, strict=True)):
            cam2 = pose.inverse().apply(pwj)
            cam2 = cam2 + rng.standard_normal(cam2.shape) * fc.noise_sigma_m * fc.noise
            vis = in_view(cam2[:, J["SpineBase"]], rig)
            jv = in_view(cam2, rig)
            cam2[~jv] = np.nan
            idx = np.arange(a, b)[vis]
            second[idx] = cam2[vis]
            second_on[idx] = True
            second_first[idx] = first
            second_id[idx] = KINECT_ID_BASE + 1000 + e
        fflags[second_on] |= np.uint16(FrameFault.SECOND_PERSON)
        drop_draw = rng.random(n)
        keep = ~(drop_draw < fc.drop_rate) if fc.drops else np.ones(n, dtype=bool)
        kept = np.nonzero(keep)[0]
        before = np.concatenate([[False], ~keep[:-1]])  # previous frame was dropped
        dropped_before = np.zeros(n, dtype=bool)
        # mark the first kept frame after each run of drops
        run_end = before & keep
        dropped_before[run_end] = True
        fflags[dropped_before] |= np.uint16(FrameFault.DROPPED_BEFORE)
        # -- clocks -------------------------------------------------------------------------
        offset, drift, jitter = _clock(fc, rng)
        jit = rng.standard_normal(n) * jitter
        host = true_t + offset + np.round(drift * true_t + jit).astype(np.int64)
        host = np.maximum.accumulate(host + np.arange(n)) - np.arange(n)  # strictly increasing
        device_epoch = int(rng.integers(10**9, 10**12))
        device = device_epoch + np.round(k * period).astype(np.int64)
        # -- assemble bodies --------------------------------------------------------------------
        subj_on = ~lost
        counts = (subj_on.astype(np.int16) + second_on.astype(np.int16))[kept]
        mb = 2 if second_on[kept].any() else 1
        m = kept.size
        pos = np.full((m, mb, N_JOINTS, 3), np.nan)
        st = np.zeros((m, mb, N_JOINTS), dtype=np.uint8)
        ids = np.zeros((m, mb), dtype=np.uint64)
        so, sec, sf = subj_on[kept], second_on[kept], second_first[kept]
        # slot of the subject: 0 unless the second person is listed first
        subj_slot = np.where(sec & sf & so, 1, 0)
        sec_slot = np.where(so & ~sf, 1, 0)
        rows = np.arange(m)
        pos[rows[so], subj_slot[so]] = meas[kept][so]
        st[rows[so], subj_slot[so]] = state[kept][so]
        ids[rows[so], subj_slot[so]] = sub_id[kept][so].astype(np.uint64)
        if mb == 2:
            sec2 = second[kept]
            pos[rows[sec], sec_slot[sec]] = sec2[sec]
            st[rows[sec], sec_slot[sec]] = np.where(np.isfinite(sec2[sec]).all(-1), TrackingState.TRACKED,
                                                    TrackingState.NOT_TRACKED)
            ids[rows[sec], sec_slot[sec]] = second_id[kept][sec]
        raws[s] = RawBodies(s, host[kept], device[kept], counts, ids, pos, st, KINECT_V2)
        infos[s] = SensorInfo(sensor=s, model="kinect_v2", serial=f"SIM{si + 1:04d}",
                              nominal_rate_hz=float(config.rate_hz), joint_set=KINECT_V2,
                              known_pose=pose, source="simulate")
        faults[s] = flags[kept]
        frame_faults[s] = fflags[kept]
        true_ts[s] = true_t[kept]
        host_ts[s] = host[kept]
        offsets[s] = offset
        drifts[s] = drift
        sensor_truth[s] = cam_true[kept]
        slots[s] = np.where(so, subj_slot, -1).astype(np.int8)
    # one frame more than the sensors have, so every sensor frame (phase < one period) lies
    # inside the truth grid and interpolates without extrapolation
    grid = np.round(np.arange(n + 1) * period).astype(np.int64)
    truth = Truth(
        t_ns=grid, world=walker.joints(grid * 1e-9), poses=poses,
        clock_offset_ns=offsets, clock_drift=drifts, faults=faults, frame_faults=frame_faults,
        true_t_ns=true_ts, host_t_ns=host_ts, joint_set=KINECT_V2,
    )
    return SimResult(raws=raws, infos=infos, truth=truth, reference=ref, sensor_truth=sensor_truth,
                     subject_slot=slots, config=config)
