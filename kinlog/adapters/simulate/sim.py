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

``simulate_chunks(config, chunk_s)`` yields the session a time chunk at a time (each a
``SimResult`` of that chunk's frames), for long sessions in bounded memory: a first pass per
sensor (``plan.py``) makes the draws that are not per frame and positions a generator at each
per-frame random array, so the chunks draw exactly the numbers of the whole session; their
concatenation is bit-identical to ``simulate(config)``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import lfilter

from kinlog.adapters.simulate import faults as fm
from kinlog.adapters.simulate.body import N_JOINTS, make_walker
from kinlog.adapters.simulate.config import FaultConfig, SimConfig
from kinlog.adapters.simulate.plan import (
    KINECT_ID_BASE,
    Passer,
    SensorPlan,
    Session,
    chunk_bounds,
    frame_grid,
    passers_by,
    plan_sensor,
)
from kinlog.adapters.simulate.rig import in_view, rig_poses
from kinlog.joints import KINECT_V2
from kinlog.types import (
    Fault,
    FrameFault,
    RawBodies,
    SensorInfo,
    TrackingState,
    Truth,
)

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


def simulate(config: SimConfig | None = None) -> SimResult:
    """Simulate one session. Deterministic for a given ``config`` (including its seed).

    Raises ParameterError (from the config classes) for impossible parameters.
    """
    config = config or SimConfig()
    (whole,) = simulate_chunks(config, 0.0)
    return whole


def simulate_chunks(config: SimConfig, chunk_s: float) -> Iterator[SimResult]:
    """The session of ``config`` in time chunks of ``chunk_s`` seconds (0: one chunk): one
    ``SimResult`` per chunk, in time order, holding that chunk's frames only (the truth's last
    grid frame, one past the session, comes with the last chunk). Concatenated, the chunks are
    exactly ``simulate(config)``: the same random numbers drawn in the same order (``plan.py``).
    """
    rig = config.rig
    n = config.n_frames
    chunk_frames = 0 if chunk_s <= 0 else max(1, int(math.ceil(chunk_s * config.rate_hz - 1e-9)))
    ss = np.random.SeedSequence(config.seed)
    # children: 0 subject, 1 second person, 2.. one per sensor (stable when sensors are added)
    kids = ss.spawn(2 + len(rig.sensors))
    walker = make_walker(config.subject, np.random.default_rng(kids[0]), config.duration_s)
    passers = passers_by(config, np.random.default_rng(kids[1]))
    session = Session(config, walker, passers, rig_poses(rig), chunk_frames)
    plans = {place.name: plan_sensor(session, si, place, np.random.default_rng(kids[2 + si]))
             for si, place in enumerate(rig.sensors)}
    for f0, f1 in chunk_bounds(n, chunk_frames):
        yield _chunk(session, plans, f0, f1)


def _chunk(session: Session, plans: dict[str, SensorPlan], f0: int, f1: int) -> SimResult:
    """Frames [f0, f1) of every sensor, and the truth on the grid frames [f0, f1) (plus frame
    n, one past the session, in the last chunk: every sensor frame, phase < one period, then
    lies inside the truth grid and interpolates without extrapolation)."""
    config = session.config
    runs = {s: _render(session, p, f0, f1) for s, p in plans.items()}
    grid = frame_grid(f0, f1 + (f1 == config.n_frames), config.rate_hz)
    truth = Truth(
        t_ns=grid, world=session.walker.joints(grid * 1e-9), poses=session.poses,
        clock_offset_ns={s: p.offset for s, p in plans.items()}, clock_drift={s: p.drift for s, p in plans.items()},
        faults={s: r.faults for s, r in runs.items()}, frame_faults={s: r.frame_faults for s, r in runs.items()},
        true_t_ns={s: r.true_t for s, r in runs.items()}, host_t_ns={s: r.host for s, r in runs.items()},
        joint_set=KINECT_V2,
    )
    return SimResult(raws={s: r.raw for s, r in runs.items()}, infos={s: r.info for s, r in runs.items()},
                     truth=truth, reference=config.rig.reference_name,
                     sensor_truth={s: r.sensor_truth for s, r in runs.items()},
                     subject_slot={s: r.slot for s, r in runs.items()}, config=config)


@dataclass(frozen=True, eq=False)
class _SensorRun:
    """One simulated sensor over a chunk: its raw bodies and info, and its truth per kept raw
    frame (m frames).

    Attributes:
        raw: RawBodies; info: SensorInfo (true pose as ``known_pose``).
        faults: uint16 (m, 25) Fault bits; frame_faults: uint16 (m,) FrameFault bits.
        true_t: int64 (m,) ns capture instants; host: int64 (m,) ns host timestamps.
        sensor_truth: float64 (m, 25, 3) m, true joints (true labels) in the sensor frame.
        slot: int8 (m,), the subject's body slot, -1 where absent.
    """

    raw: RawBodies
    info: SensorInfo
    faults: np.ndarray
    frame_faults: np.ndarray
    true_t: np.ndarray
    host: np.ndarray
    sensor_truth: np.ndarray
    slot: np.ndarray


def _render(session: Session, plan: SensorPlan, f0: int, f1: int) -> _SensorRun:
    """Steps 1-7 of the module docstring for frames [f0, f1) of one sensor, drawing from its
    plan's streams (so chunks must come in order)."""
    config = session.config
    fc = config.faults
    k = f1 - f0
    s = plan.place.name
    true_t = frame_grid(f0, f1, config.rate_hz) + plan.phase
    world = session.walker.joints(true_t * 1e-9)
    cam_true = plan.pose.inverse().apply(world)
    rep = _Report(cam_true.copy(), np.full((k, N_JOINTS), TrackingState.TRACKED, dtype=np.uint8),
                  np.zeros((k, N_JOINTS), dtype=np.uint16))
    noise = _noise(config, plan, world, cam_true)
    if fc.bias:
        rep.meas += plan.bias[None]
    rep.meas += noise
    missing = _occlusion(config, plan, world, cam_true, noise, rep, f0)
    _spikes(fc, plan, missing, cam_true, rep)
    _not_given_and_gross(fc, missing, cam_true, rep)
    fflags = np.zeros(k, dtype=np.uint16)
    passer_lost = _hidden_by_passers(fc, plan, world, rep, f0, f1)
    rep = _relabel(plan, rep, f0, f1)
    lost = _mask(plan.lost_eps, f0, f1) if fc.body_lost else np.zeros(k, dtype=bool)
    lost |= passer_lost
    fflags[lost] |= np.uint16(FrameFault.BODY_LOST)
    rep.flags[lost] = F_NT | (F_MIRROR if plan.mirrored else np.uint16(0))
    second = _second_person(plan.passers, f0, f1)
    fflags[second.on] |= np.uint16(FrameFault.SECOND_PERSON)
    drop_draw = plan.streams.drop.random(k)
    keep = ~(drop_draw < fc.drop_rate) if fc.drops else np.ones(k, dtype=bool)
    kept = np.nonzero(keep)[0]
    before = np.concatenate([[not plan.carry.last_kept], ~keep[:-1]])  # previous frame was dropped
    plan.carry.last_kept = bool(keep[-1])
    fflags[before & keep] |= np.uint16(FrameFault.DROPPED_BEFORE)  # the first kept frame after drops
    host = _host_clock(plan, true_t, f0)
    device = plan.device_epoch + frame_grid(f0, f1, config.rate_hz)
    raw, slot = _bodies(s, host, device, rep, lost, second, kept, plan)
    info = SensorInfo(sensor=s, model="kinect_v2", serial=f"SIM{plan.si + 1:04d}",
                      nominal_rate_hz=float(config.rate_hz), joint_set=KINECT_V2,
                      known_pose=plan.pose, source="simulate")
    return _SensorRun(raw=raw, info=info, faults=rep.flags[kept], frame_faults=fflags[kept], true_t=true_t[kept],
                      host=host[kept], sensor_truth=cam_true[kept], slot=slot)


def _mask(eps: list[tuple[int, int]], f0: int, f1: int) -> np.ndarray:
    """bool (f1 - f0,): frames [f0, f1) inside one of the episodes ``eps`` ([a, b) frames)."""
    m = np.zeros(f1 - f0, dtype=bool)
    for a, b in eps:
        if a < f1 and b > f0:
            m[max(a, f0) - f0:min(b, f1) - f0] = True
    return m


def _host_clock(plan: SensorPlan, true_t: np.ndarray, f0: int) -> np.ndarray:
    """int64 (k,) ns host timestamps of capture instants ``true_t`` (frames f0..): offset,
    drift and jitter, made strictly increasing over the whole session."""
    jit = plan.streams.jit.standard_normal(true_t.shape[0]) * plan.jitter
    host = true_t + plan.offset + np.round(plan.drift * true_t + jit).astype(np.int64)
    idx = np.arange(f0, f0 + true_t.shape[0])
    run = np.maximum(np.maximum.accumulate(host + idx), plan.carry.host_max)
    plan.carry.host_max = int(run[-1])
    return run - idx


def _ar1(gen: np.random.Generator, shape: tuple[int, ...], rho: float, n: int,
         z: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The next ``shape[0]`` frames of unit-variance AR(1) noise along axis 0 (``fm.ar1_noise``
    over the whole session of ``n`` frames, continued from filter state ``z``; None at the
    session's first frame, which starts in the stationary distribution). Returns (noise, state)."""
    w = gen.standard_normal(shape)
    if rho <= 0 or n < 2:
        return w, z
    b, a = [np.sqrt(1 - rho * rho)], [1.0, -rho]
    if z is None:
        if shape[0] == 1:
            return w, rho * w[:1]
        rest, zf = lfilter(b, a, w[1:], axis=0, zi=rho * w[:1])
        return np.concatenate([w[:1], rest], axis=0), zf
    y, zf = lfilter(b, a, w, axis=0, zi=z)
    return y, zf


def _noise(config: SimConfig, plan: SensorPlan, world: np.ndarray, cam_true: np.ndarray) -> np.ndarray:
    """Noise float64 (k, 25, 3) m, sensor frame: AR(1) Gaussian noise, partly shared within a
    limb, whose sigma grows with distance and for joints seen edge-on, larger along the depth
    axis. ``world`` and ``cam_true`` (k, 25, 3) m: the truth in the world and the sensor frame."""
    fc = config.faults
    k = cam_true.shape[0]
    dt = 1.0 / config.rate_hz
    carry = plan.carry
    # every random stream is drawn whether or not its fault is on, so switching one fault off
    # leaves the others unchanged for the same seed
    rho = math.exp(-dt / fc.noise_tau_s) if fc.noise_tau_s > 0 else 0.0
    unit, carry.unit_z = _ar1(plan.streams.unit, (k, N_JOINTS, 3), rho, config.n_frames, carry.unit_z)
    shared, carry.shared_z = _ar1(plan.streams.shared, (k, len(fm.NOISE_GROUPS), 3), rho, config.n_frames,
                                  carry.shared_z)
    cshare = fc.noise_shared_fraction
    unit = math.sqrt(1.0 - cshare) * unit + math.sqrt(cshare) * shared[:, fm.noise_group()]
    if not fc.noise:
        return np.zeros_like(unit)
    dist = np.linalg.norm(cam_true, axis=-1)
    sigma = (fc.noise_sigma_m * fm.joint_noise_scale()[None]
             * (dist / fc.noise_ref_distance_m) ** fc.noise_distance_exponent
             * (1.0 + fc.noise_edge_gain * fm.edge_on(plan.pose.translation, world)))
    unit[..., 2] *= fc.noise_depth_factor  # Kinect error is largest along the depth axis
    return unit * sigma[..., None]


def _occlusion(config: SimConfig, plan: SensorPlan, world: np.ndarray, cam_true: np.ndarray, noise: np.ndarray,
               rep: _Report, f0: int) -> np.ndarray:
    """Self-occlusion (geometric), in place on ``rep``: per hidden piece (``plan.pieces``) a
    joint drifts towards the sensor or snaps onto the other limb's joint (INFERRED, sometimes
    still TRACKED), or is not given. Returns bool (k, 25): joints not given (hidden that way,
    or outside the view)."""
    fc = config.faults
    k = cam_true.shape[0]
    f1 = f0 + k
    dt = 1.0 / config.rate_hz
    missing = ~in_view(cam_true, config.rig)
    if not fc.occlusion:
        return missing
    p = plan.pieces
    drift_scale, _ = fm.occlusion_tables()
    toward = plan.pose.translation - world  # towards the sensor: the visible side of the body
    toward[..., 1] = 0.0
    toward /= np.maximum(np.linalg.norm(toward, axis=-1, keepdims=True), 1e-9)
    toward_cam = toward @ plan.pose.rotation  # world direction -> camera frame (R^T v)
    for i in np.flatnonzero((p.start < f1) & (p.stop > f0)).tolist():
        j, a = int(p.col[i]), int(p.start[i])
        lo, hi = max(a, f0), min(int(p.stop[i]), f1)
        r = slice(lo - f0, hi - f0)
        if p.lost[i]:
            missing[r, j] = True
            continue
        if p.snap[i]:
            rep.meas[r, j] = cam_true[r, MIRROR[j]] + noise[r, j] + p.off[i]
            rep.flags[r, j] |= F_SNAP
        else:
            size = p.scale[i] * fc.drift_max_m * drift_scale[j]
            ramp = 1.0 - np.exp(-(np.arange(lo - a, hi - a) + 1) * dt / fc.drift_tau_s)
            rep.meas[r, j] += (size * ramp)[:, None] * toward_cam[r, j]
            rep.flags[r, j] |= F_DRIFT
        if not p.tracked[i]:
            rep.state[r, j] = TrackingState.INFERRED
    return missing


def _spikes(fc: FaultConfig, plan: SensorPlan, missing: np.ndarray, cam_true: np.ndarray, rep: _Report) -> None:
    """Gross spikes, in place on ``rep`` (never on a joint not given, ``missing`` bool (k, 25));
    each lands farther than ``gross_threshold_m`` from the truth ``cam_true`` (k, 25, 3) m."""
    k = missing.shape[0]
    st = plan.streams
    spike_draw = st.spike_draw.random((k, N_JOINTS))
    spike_dir = st.spike_dir.standard_normal((k, N_JOINTS, 3))
    spike_len = st.spike_len.uniform(*fc.spike_size_m, (k, N_JOINTS))
    spike_state = st.spike_state.random((k, N_JOINTS))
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
    sts = state[sp]
    sts[spike_state[sp] >= fc.spike_reported_tracked] = TrackingState.INFERRED
    state[sp] = sts


def _hidden_by_passers(fc: FaultConfig, plan: SensorPlan, world: np.ndarray, rep: _Report, f0: int,
                       f1: int) -> np.ndarray:
    """A passer-by hides the subject's joints behind them (pure geometry, no draws), in place
    on ``rep``. ``world`` (k, 25, 3) m: the subject, world frame. Returns bool (k,): frames
    where the body is mostly covered (Kinect loses it); partly covered joints are not given."""
    passer_lost = np.zeros(world.shape[0], dtype=bool)
    for p in plan.passers:
        lo, hi = max(p.a, f0), min(p.b, f1)
        if lo >= hi:
            continue
        r = slice(lo - f0, hi - f0)
        hid = fm.hidden_by_other(plan.pose.translation, world[r], p.world[lo - p.a:hi - p.a], p.height_m,
                                 fc.occlusion_margin_m)
        # mostly covered: Kinect loses the body; partly: the covered joints are not given
        gone = hid.mean(axis=1) > 0.5
        passer_lost[r] = gone
        hid[gone] = False
        m_, s_, f_ = rep.meas[r], rep.state[r], rep.flags[r]
        m_[hid] = np.nan
        s_[hid] = TrackingState.NOT_TRACKED
        f_[hid] = F_NT
    return passer_lost


def _relabel(plan: SensorPlan, rep: _Report, f0: int, f1: int) -> _Report:
    """Leg swaps (side views: the plan's episodes), then whole-body mirroring (sensors behind
    the subject). Leg swaps are applied in place; returns the relabelled report."""
    meas, state, flags = rep.meas, rep.state, rep.flags
    if plan.swap is not None:
        swap = _mask(plan.swap, f0, f1)
        meas[swap] = meas[swap][:, LEG_MIRROR]
        state[swap] = state[swap][:, LEG_MIRROR]
        flags[swap] = flags[swap][:, LEG_MIRROR]
        flags[np.ix_(swap, LEG_JOINTS)] |= F_SWAP
    if plan.mirrored:  # Kinect assumes the body faces it: left/right exchanged all along
        return _Report(meas[:, MIRROR], state[:, MIRROR], flags[:, MIRROR] | F_MIRROR)
    return rep


def _second_person(passers: list[Passer], f0: int, f1: int) -> _Second:
    """The passers-by as this sensor reports them in frames [f0, f1) (``plan.passers``)."""
    k = f1 - f0
    second = np.full((k, N_JOINTS, 3), np.nan)
    second_on = np.zeros(k, dtype=bool)
    second_first = np.zeros(k, dtype=bool)
    second_id = np.zeros(k, dtype=np.uint64)
    for p in passers:
        lo, hi = max(p.a, f0), min(p.b, f1)
        if lo >= hi:
            continue
        vis = p.vis[lo - p.a:hi - p.a]
        idx = np.arange(lo, hi)[vis] - f0
        second[idx] = p.cam[lo - p.a:hi - p.a][vis]
        second_on[idx] = True
        second_first[idx] = p.first
        second_id[idx] = p.body_id
    return _Second(second, second_on, second_first, second_id)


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


def _bodies(s: str, host: np.ndarray, device: np.ndarray, rep: _Report, lost: np.ndarray, second: _Second,
            kept: np.ndarray, plan: SensorPlan) -> tuple[RawBodies, np.ndarray]:
    """(RawBodies of the ``kept`` frames, int8 (m,) the subject's slot, -1 where absent):
    the subject (a new tracking id after every lost episode, as the Kinect SDK does) and the
    second person in ``plan.n_slots`` body slots. ``host``, ``device``: int64 (k,) ns timestamps."""
    carry = plan.carry
    new_episode = np.concatenate([[lost[0] and not carry.last_lost], (lost[1:] & ~lost[:-1])])
    sub_id = KINECT_ID_BASE + 1 + carry.n_lost + np.cumsum(new_episode)
    carry.n_lost, carry.last_lost = int(sub_id[-1] - KINECT_ID_BASE - 1), bool(lost[-1])
    subj_on = ~lost
    counts = (subj_on.astype(np.int16) + second.on.astype(np.int16))[kept]
    mb = plan.n_slots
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
