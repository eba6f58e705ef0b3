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


@dataclass(eq=False)
class _Report:
    """One sensor's report of the subject on the truth frame grid (n frames), reported labels.

    Attributes:
        meas: float64 (n, 25, 3) m, sensor frame (NaN: not given).
        state: uint8 (n, 25) TrackingState; flags: uint16 (n, 25) Fault bits.
    """

    meas: np.ndarray
    state: np.ndarray
    flags: np.ndarray


def _noise(config: SimConfig, pose: RigidTransform, world: np.ndarray, cam_true: np.ndarray,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(bias float64 (25, 3) m, noise float64 (n, 25, 3) m, sensor frame) of one sensor: a
    constant per-joint bias and AR(1) Gaussian noise, partly shared within a limb, whose sigma
    grows with distance and for joints seen edge-on, larger along the depth axis. ``world``
    and ``cam_true`` (n, 25, 3) m: the truth in the world and the sensor frame."""
    fc = config.faults
    n = cam_true.shape[0]
    dt = 1.0 / config.rate_hz
    # draw every random stream unconditionally so switching one fault off leaves the others
    # unchanged for the same seed
    bias = rng.standard_normal((N_JOINTS, 3)) * fc.bias_sigma_m
    rho = math.exp(-dt / fc.noise_tau_s) if fc.noise_tau_s > 0 else 0.0
    unit = fm.ar1_noise(rng, (n, N_JOINTS, 3), rho)
    shared = fm.ar1_noise(rng, (n, len(fm.NOISE_GROUPS), 3), rho)[:, fm.noise_group()]
    cshare = fc.noise_shared_fraction
    unit = math.sqrt(1.0 - cshare) * unit + math.sqrt(cshare) * shared
    if not fc.noise:
        return bias, np.zeros_like(unit)
    dist = np.linalg.norm(cam_true, axis=-1)
    sigma = (fc.noise_sigma_m * fm.joint_noise_scale()[None]
             * (dist / fc.noise_ref_distance_m) ** fc.noise_distance_exponent
             * (1.0 + fc.noise_edge_gain * fm.edge_on(pose.translation, world)))
    unit[..., 2] *= fc.noise_depth_factor  # Kinect error is largest along the depth axis
    return bias, unit * sigma[..., None]


def _occlusion(config: SimConfig, pose: RigidTransform, walker: Walker, world: np.ndarray, cam_true: np.ndarray,
               noise: np.ndarray, rep: _Report, rng: np.random.Generator) -> np.ndarray:
    """Self-occlusion (geometric), in place on ``rep``: per hidden run a joint drifts towards
    the sensor or snaps onto the other limb's joint (INFERRED, sometimes still TRACKED), or is
    not given. Returns bool (n, 25): joints not given (hidden that way, or outside the view)."""
    fc = config.faults
    n = cam_true.shape[0]
    dt = 1.0 / config.rate_hz
    c = pose.translation
    r_kind = rng.random(n * N_JOINTS)  # per-run draws, indexed by run number
    r_scale = rng.uniform(0.0, 1.0, n * N_JOINTS)
    r_state = rng.random(n * N_JOINTS)
    r_off = rng.standard_normal((n * N_JOINTS, 3)) * 0.02
    missing = ~in_view(cam_true, config.rig)
    if not fc.occlusion:
        return missing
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
            rep.meas[a:b, j] = cam_true[a:b, MIRROR[j]] + noise[a:b, j] + r_off[i]
            rep.flags[a:b, j] |= F_SNAP
        else:
            size = r_scale[i] * fc.drift_max_m * drift_scale[j]
            ramp = 1.0 - np.exp(-(np.arange(b - a) + 1) * dt / fc.drift_tau_s)
            rep.meas[a:b, j] += (size * ramp)[:, None] * toward_cam[a:b, j]
            rep.flags[a:b, j] |= F_DRIFT
        if not tracked[i]:
            rep.state[a:b, j] = TrackingState.INFERRED
    return missing


def _spikes(fc: FaultConfig, missing: np.ndarray, cam_true: np.ndarray, rep: _Report,
            rng: np.random.Generator) -> None:
    """Gross spikes, in place on ``rep`` (never on a joint not given, ``missing`` bool (n, 25));
    each lands farther than ``gross_threshold_m`` from the truth ``cam_true`` (n, 25, 3) m."""
    n = missing.shape[0]
    spike_draw = rng.random((n, N_JOINTS))
    spike_dir = rng.standard_normal((n, N_JOINTS, 3))
    spike_len = rng.uniform(*fc.spike_size_m, (n, N_JOINTS))
    spike_state = rng.random((n, N_JOINTS))
    if not fc.spikes:
        return
    meas, state = rep.meas, rep.state
    sp = (spike_draw < fc.spike_rate) & ~missing
    u = spike_dir[sp] / np.linalg.norm(spike_dir[sp], axis=-1, keepdims=True)
    vec = u * spike_len[sp][:, None]
    # a spike is gross by construction: it never lands within the threshold of the truth
    err = meas[sp] + vec - cam_true[sp]
    short = np.linalg.norm(err, axis=-1) < fc.gross_threshold_m + 0.01
    vec[short] += u[short] * (fc.gross_threshold_m + 0.05)
    meas[sp] += vec
    rep.flags[sp] |= F_SPIKE
    st = state[sp]
    st[spike_state[sp] >= fc.spike_reported_tracked] = TrackingState.INFERRED
    state[sp] = st


def _not_given_and_gross(fc: FaultConfig, missing: np.ndarray, cam_true: np.ndarray, rep: _Report) -> None:
    """In place on ``rep``: joints ``missing`` bool (n, 25) become NaN / NOT_TRACKED; every
    joint farther than ``gross_threshold_m`` from the truth ``cam_true`` (n, 25, 3) m is GROSS."""
    meas, flags = rep.meas, rep.flags
    meas[missing] = np.nan
    rep.state[missing] = TrackingState.NOT_TRACKED
    flags[missing] = F_NT
    err = np.linalg.norm(meas - cam_true, axis=-1)
    gross = np.isfinite(err) & (err > fc.gross_threshold_m)
    # a snap that lands within the threshold (the limbs were close) is only an inferred joint
    small_snap = ((flags & F_SNAP) != 0) & ~gross
    flags[small_snap] = (flags[small_snap] & ~F_SNAP) | F_DRIFT
    flags[gross] |= F_GROSS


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
    rep = _Report(cam_true.copy(), np.full((n, N_JOINTS), TrackingState.TRACKED, dtype=np.uint8),
                  np.zeros((n, N_JOINTS), dtype=np.uint16))
    bias, noise = _noise(config, pose, world, cam_true, rng)
    if fc.bias:
        rep.meas += bias[None]
    rep.meas += noise
    missing = _occlusion(config, pose, walker, world, cam_true, noise, rep, rng)
    _spikes(fc, missing, cam_true, rep, rng)
    _not_given_and_gross(fc, missing, cam_true, rep)
    return rep.meas, rep.state, rep.flags, cam_true, world


@dataclass(frozen=True, eq=False)
class _Session:
    """What every sensor of one simulated session shares.

    Attributes:
        config: SimConfig; walker: the subject; passers: second-person episodes
            (``_passers_by``); poses: sensor -> true pose (sensor -> world).
        truth_t: int64 (n,) ns, the reference's capture instants (the truth frame grid).
    """

    config: SimConfig
    walker: Walker
    passers: list[tuple[int, int, Walker, bool]]
    poses: dict[str, RigidTransform]
    truth_t: np.ndarray


@dataclass(frozen=True, eq=False)
class _SensorRun:
    """One simulated sensor: its raw bodies and info, and its truth per kept raw frame (m frames).

    Attributes:
        raw: RawBodies; info: SensorInfo (true pose as ``known_pose``).
        faults: uint16 (m, 25) Fault bits; frame_faults: uint16 (m,) FrameFault bits.
        true_t: int64 (m,) ns capture instants; host: int64 (m,) ns host timestamps.
        offset: host clock offset (ns); drift: host clock drift (s/s).
        sensor_truth: float64 (m, 25, 3) m, true joints (true labels) in the sensor frame.
        slot: int8 (m,), the subject's body slot, -1 where absent.
    """

    raw: RawBodies
    info: SensorInfo
    faults: np.ndarray
    frame_faults: np.ndarray
    true_t: np.ndarray
    host: np.ndarray
    offset: int
    drift: float
    sensor_truth: np.ndarray
    slot: np.ndarray


def simulate(config: SimConfig | None = None) -> SimResult:
    """Simulate one session. Deterministic for a given ``config`` (including its seed).

    Raises ParameterError (from the config classes) for impossible parameters.
    """
    config = config or SimConfig()
    rig = config.rig
    n = config.n_frames
    period = 1e9 / config.rate_hz
    ss = np.random.SeedSequence(config.seed)
    # children: 0 subject, 1 second person, 2.. one per sensor (stable when sensors are added)
    kids = ss.spawn(2 + len(rig.sensors))
    walker = make_walker(config.subject, np.random.default_rng(kids[0]), config.duration_s)
    passers = _passers_by(config, np.random.default_rng(kids[1]))
    poses = rig_poses(rig)
    session = _Session(config, walker, passers, poses, np.round(np.arange(n) * period).astype(np.int64))
    runs = {place.name: _simulate_sensor(session, si, place, np.random.default_rng(kids[2 + si]))
            for si, place in enumerate(rig.sensors)}
    # one frame more than the sensors have, so every sensor frame (phase < one period) lies
    # inside the truth grid and interpolates without extrapolation
    grid = np.round(np.arange(n + 1) * period).astype(np.int64)
    truth = Truth(
        t_ns=grid, world=walker.joints(grid * 1e-9), poses=poses,
        clock_offset_ns={s: r.offset for s, r in runs.items()}, clock_drift={s: r.drift for s, r in runs.items()},
        faults={s: r.faults for s, r in runs.items()}, frame_faults={s: r.frame_faults for s, r in runs.items()},
        true_t_ns={s: r.true_t for s, r in runs.items()}, host_t_ns={s: r.host for s, r in runs.items()},
        joint_set=KINECT_V2,
    )
    return SimResult(raws={s: r.raw for s, r in runs.items()}, infos={s: r.info for s, r in runs.items()},
                     truth=truth, reference=rig.reference_name,
                     sensor_truth={s: r.sensor_truth for s, r in runs.items()},
                     subject_slot={s: r.slot for s, r in runs.items()}, config=config)


def _simulate_sensor(session: _Session, si: int, place: SensorPlacement, rng: np.random.Generator) -> _SensorRun:
    """Steps 1-7 of the module docstring for sensor number ``si`` (its own random stream ``rng``)."""
    config = session.config
    fc = config.faults
    n = config.n_frames
    period = 1e9 / config.rate_hz
    s = place.name
    pose = session.poses[s]
    phase = 0 if s == config.rig.reference_name else int(rng.integers(0, int(period)))
    true_t = session.truth_t + phase
    meas, state, flags, cam_true, world = _measure(config, place, pose, session.walker, true_t, rng)
    rep = _Report(meas, state, flags)
    fflags = np.zeros(n, dtype=np.uint16)
    passer_world = [pw.joints(true_t[a:b] * 1e-9) for a, b, pw, _ in session.passers]
    passer_lost = _hidden_by_passers(fc, pose, world, session.passers, passer_world, rep)
    rep, mirrored = _relabel(config, place, pose, world, rep, rng)
    # -- lost bodies, second person, drops ------------------------------------------------
    lost_eps = fm.episodes(rng, n, config.rate_hz, fc.body_lost_rate_per_s, fc.body_lost_duration_s)
    lost = fm.mask_from(lost_eps, n) if fc.body_lost else np.zeros(n, dtype=bool)
    lost |= passer_lost
    fflags[lost] |= np.uint16(FrameFault.BODY_LOST)
    rep.flags[lost] = F_NT | (F_MIRROR if mirrored else np.uint16(0))
    second = _second_person(config, pose, session.passers, passer_world, rng)
    fflags[second.on] |= np.uint16(FrameFault.SECOND_PERSON)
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
    device = device_epoch + np.round(np.arange(n) * period).astype(np.int64)
    raw, slot = _bodies(s, host, device, rep, lost, second, kept)
    info = SensorInfo(sensor=s, model="kinect_v2", serial=f"SIM{si + 1:04d}",
                      nominal_rate_hz=float(config.rate_hz), joint_set=KINECT_V2,
                      known_pose=pose, source="simulate")
    return _SensorRun(raw=raw, info=info, faults=rep.flags[kept], frame_faults=fflags[kept], true_t=true_t[kept],
                      host=host[kept], offset=offset, drift=drift, sensor_truth=cam_true[kept], slot=slot)


def _hidden_by_passers(fc: FaultConfig, pose: RigidTransform, world: np.ndarray,
                       passers: list[tuple[int, int, Walker, bool]], passer_world: list[np.ndarray],
                       rep: _Report) -> np.ndarray:
    """A passer-by hides the subject's joints behind them (pure geometry, no draws), in place
    on ``rep``. ``world`` (n, 25, 3) m: the subject; ``passer_world``: each episode's passer
    (its frames, 25, 3) m, world frame. Returns bool (n,): frames where the body is mostly
    covered (Kinect loses it); partly covered joints are not given."""
    passer_lost = np.zeros(world.shape[0], dtype=bool)
    for (a, b, pw, _), pwj in zip(passers, passer_world, strict=True):
        hid = fm.hidden_by_other(pose.translation, world[a:b], pwj, pw.subject.height_m, fc.occlusion_margin_m)
        # mostly covered: Kinect loses the body; partly: the covered joints are not given
        gone = hid.mean(axis=1) > 0.5
        passer_lost[a:b] = gone
        hid[gone] = False
        sub = (slice(a, b),)
        m_, s_, f_ = rep.meas[sub], rep.state[sub], rep.flags[sub]
        m_[hid] = np.nan
        s_[hid] = TrackingState.NOT_TRACKED
        f_[hid] = F_NT
    return passer_lost


def _relabel(config: SimConfig, place: SensorPlacement, pose: RigidTransform, world: np.ndarray, rep: _Report,
             rng: np.random.Generator) -> tuple[_Report, bool]:
    """Leg swaps (side views: episodes at a rate growing with how edge-on the pelvis is seen),
    then whole-body mirroring (sensors behind the subject). Returns (the relabelled report,
    mirrored); leg swaps are applied in place."""
    fc = config.faults
    n = world.shape[0]
    meas, state, flags = rep.meas, rep.state, rep.flags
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
        return _Report(meas[:, MIRROR], state[:, MIRROR], flags[:, MIRROR] | F_MIRROR), True
    return rep, False


@dataclass(frozen=True, eq=False)
class _Second:
    """The second person as one sensor reports them, on the truth frame grid (n frames).

    Attributes:
        pos: float64 (n, 25, 3) m, sensor frame (NaN: not seen or not in view).
        on: bool (n,), the second person is reported; first: bool (n,), listed before the subject.
        ids: uint64 (n,), their tracking id.
    """

    pos: np.ndarray
    on: np.ndarray
    first: np.ndarray
    ids: np.ndarray


def _second_person(config: SimConfig, pose: RigidTransform, passers: list[tuple[int, int, Walker, bool]],
                   passer_world: list[np.ndarray], rng: np.random.Generator) -> _Second:
    """The passers-by as this sensor reports them (with noise), where their pelvis is in view."""
    fc = config.faults
    n = config.n_frames
    rig = config.rig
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
    return _Second(second, second_on, second_first, second_id)


def _bodies(s: str, host: np.ndarray, device: np.ndarray, rep: _Report, lost: np.ndarray, second: _Second,
            kept: np.ndarray) -> tuple[RawBodies, np.ndarray]:
    """(RawBodies of the ``kept`` frames, int8 (m,) the subject's slot, -1 where absent):
    the subject (a new tracking id after every lost episode, as the Kinect SDK does) and the
    second person in up to two body slots. ``host``, ``device``: int64 (n,) ns timestamps."""
    sub_id = KINECT_ID_BASE + 1 + np.cumsum(np.concatenate([[0], (lost[1:] & ~lost[:-1])]))
    subj_on = ~lost
    counts = (subj_on.astype(np.int16) + second.on.astype(np.int16))[kept]
    mb = 2 if second.on[kept].any() else 1
    m = kept.size
    pos = np.full((m, mb, N_JOINTS, 3), np.nan)
    st = np.zeros((m, mb, N_JOINTS), dtype=np.uint8)
    ids = np.zeros((m, mb), dtype=np.uint64)
    so, sec, sf = subj_on[kept], second.on[kept], second.first[kept]
    # slot of the subject: 0 unless the second person is listed first
    subj_slot = np.where(sec & sf & so, 1, 0)
    sec_slot = np.where(so & ~sf, 1, 0)
    rows = np.arange(m)
    pos[rows[so], subj_slot[so]] = rep.meas[kept][so]
    st[rows[so], subj_slot[so]] = rep.state[kept][so]
    ids[rows[so], subj_slot[so]] = sub_id[kept][so].astype(np.uint64)
    if mb == 2:
        sec2 = second.pos[kept]
        pos[rows[sec], sec_slot[sec]] = sec2[sec]
        st[rows[sec], sec_slot[sec]] = np.where(np.isfinite(sec2[sec]).all(-1), TrackingState.TRACKED,
                                                TrackingState.NOT_TRACKED)
        ids[rows[sec], sec_slot[sec]] = second.ids[kept][sec]
    raw = RawBodies(s, host[kept], device[kept], counts, ids, pos, st, KINECT_V2)
    return raw, np.where(so, subj_slot, -1).astype(np.int8)
