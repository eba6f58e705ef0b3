"""The first pass over one simulated sensor: what the session needs before its frames are drawn.

A whole-session simulation draws each sensor's random numbers as whole-session arrays, in a
fixed order (see ``sim.py``). To draw the same numbers a chunk of frames at a time, this pass
walks that order once: the small draws (bias, clocks, episodes, the occlusion runs' pieces,
the passers-by) are made here; for every per-frame array a copy of the generator positioned at
its start is kept (``Streams``), and the array itself is skipped (uniform doubles by advancing
the bit generator, normals by drawing and discarding them a block at a time). Chunks then read
each stream in order, so their concatenation is bit-identical to the whole-session arrays.

What this pass keeps grows with the session only as events (occlusion pieces, episodes, the
passers-by's frames) and 8 bytes per frame (the pelvis edge-on score, whose mean must be taken
exactly as over the whole session); it never holds a frame array of the whole session.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from kinlog.adapters.simulate import faults as fm
from kinlog.adapters.simulate.body import N_JOINTS, J, Walker, make_walker
from kinlog.adapters.simulate.config import SensorPlacement, SimConfig
from kinlog.adapters.simulate.rig import facing_angle_deg, in_view
from kinlog.types import RigidTransform

KINECT_ID_BASE = 72057594037927936  # Kinect v2 tracking ids are large 64-bit numbers
_SKIP_BLOCK = 1 << 20  # normals drawn and discarded at once when skipping a stream


def fork(rng: np.random.Generator) -> np.random.Generator:
    """A new generator in ``rng``'s current state (``rng`` itself is not moved)."""
    g = np.random.Generator(type(rng.bit_generator)())
    g.bit_generator.state = rng.bit_generator.state
    return g


def skip_uniform(rng: np.random.Generator, count: int) -> np.random.Generator:
    """Copy of ``rng`` at a stream of ``count`` uniform doubles (one 64-bit draw each); ``rng``
    moves past them."""
    at = fork(rng)
    rng.bit_generator.advance(count)  # type: ignore[attr-defined]
    return at


def skip_normal(rng: np.random.Generator, count: int) -> np.random.Generator:
    """Copy of ``rng`` at a stream of ``count`` standard normals; ``rng`` moves past them
    (drawn and discarded: the ziggurat uses a varying number of 64-bit draws)."""
    at = fork(rng)
    while count > 0:
        k = min(count, _SKIP_BLOCK)
        rng.standard_normal(k)
        count -= k
    return at


def frame_grid(f0: int, f1: int, rate_hz: float) -> np.ndarray:
    """int64 (f1 - f0,) ns: the reference's capture instants of frames f0..f1-1."""
    return np.round(np.arange(f0, f1) * (1e9 / rate_hz)).astype(np.int64)


def chunk_bounds(n: int, chunk_frames: int) -> Iterator[tuple[int, int]]:
    """[f0, f1) frame ranges of ``chunk_frames`` (<= 0: one chunk) tiling ``n`` frames."""
    step = n if chunk_frames <= 0 else chunk_frames
    for f0 in range(0, n, max(step, 1)):
        yield f0, min(n, f0 + step)


@dataclass(frozen=True, eq=False)
class Session:
    """What every sensor of one simulated session shares.

    Attributes:
        config: SimConfig; walker: the subject; passers: second-person episodes on the truth
            frame grid (start, stop, walker, listed first); poses: sensor -> true pose.
        chunk_frames: frames per chunk (<= 0: the whole session at once).
    """

    config: SimConfig
    walker: Walker
    passers: list[tuple[int, int, Walker, bool]]
    poses: dict[str, RigidTransform]
    chunk_frames: int


@dataclass(frozen=True, eq=False)
class Streams:
    """Generators positioned at the start of each per-frame random array of one sensor, in the
    order the whole-session simulation draws them (each advanced as chunks are drawn)."""

    unit: np.random.Generator  # (n, 25, 3) normals: the joints' own AR(1) noise
    shared: np.random.Generator  # (n, 5, 3) normals: the limb groups' shared noise
    spike_draw: np.random.Generator  # (n, 25) uniform
    spike_dir: np.random.Generator  # (n, 25, 3) normals
    spike_len: np.random.Generator  # (n, 25) uniform
    spike_state: np.random.Generator  # (n, 25) uniform
    drop: np.random.Generator  # (n,) uniform
    jit: np.random.Generator  # (n,) normals


@dataclass(frozen=True, eq=False)
class Pieces:
    """Occlusion pieces (hidden runs cut into episodes), in the whole session's order (joint,
    then start): joint ``col``, frames [start, stop), and what each does (int/bool (m,);
    ``scale`` float (m,) the drift size draw in [0, 1); ``off`` float (m, 3) m, a snap's offset)."""

    col: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    snap: np.ndarray
    lost: np.ndarray
    tracked: np.ndarray
    scale: np.ndarray
    off: np.ndarray

    @staticmethod
    def empty() -> Pieces:
        z = np.zeros(0, dtype=np.intp)
        b = np.zeros(0, dtype=bool)
        return Pieces(z, z, z, b, b, b, np.zeros(0), np.zeros((0, 3)))


@dataclass(frozen=True, eq=False)
class Passer:
    """One second-person episode [a, b) as one sensor sees it: ``world`` float64 (b - a, 25, 3)
    m, their true joints (world frame); ``cam`` float64 (b - a, 25, 3) m, as reported (sensor
    frame, NaN outside the view); ``vis`` bool (b - a,) their pelvis in view; ``height_m``."""

    a: int
    b: int
    world: np.ndarray
    cam: np.ndarray
    vis: np.ndarray
    first: bool
    body_id: int
    height_m: float


@dataclass(eq=False)
class Carry:
    """What one chunk hands the next: AR(1) filter states, the last frame's drop/lost flags,
    the subject's lost-episode count and the host clock's running maximum."""

    unit_z: np.ndarray | None = None
    shared_z: np.ndarray | None = None
    last_kept: bool = True
    last_lost: bool = True
    n_lost: int = 0
    host_max: int = -(2**63)


@dataclass(eq=False)
class SensorPlan:
    """One sensor's first pass (see the module docstring)."""

    si: int
    place: SensorPlacement
    pose: RigidTransform
    phase: int
    bias: np.ndarray  # (25, 3) m
    streams: Streams
    pieces: Pieces
    swap: list[tuple[int, int]] | None  # leg-swap episodes, None when leg swaps are off for it
    mirrored: bool
    lost_eps: list[tuple[int, int]]
    passers: list[Passer]
    n_slots: int  # body slots of the raw series: 2 when a kept frame shows the second person
    offset: int
    drift: float
    jitter: float
    device_epoch: int
    carry: Carry = field(default_factory=Carry)


def clock(config: SimConfig, rng: np.random.Generator) -> tuple[int, float, float]:
    """(offset ns, drift s/s, jitter sigma ns) of one host clock."""
    fc = config.faults
    if not fc.clock:
        return 0, 0.0, 0.0
    # offsets positive so host timestamps stay >= 0 (MCAP log times are unsigned)
    jitter = fc.clock_jitter_ms * 1e6
    offset = int(round(rng.uniform(0.0, fc.clock_offset_max_ms) * 1e6 + 5 * jitter + 1e6))
    drift = float(rng.uniform(-fc.clock_drift_ppm, fc.clock_drift_ppm) * 1e-6)
    return offset, drift, jitter


def plan_sensor(session: Session, si: int, place: SensorPlacement, rng: np.random.Generator) -> SensorPlan:
    """The first pass of sensor number ``si`` over its own random stream ``rng``: the draws of
    the whole-session simulation in their order, per-frame arrays skipped (``Streams``)."""
    config = session.config
    fc = config.faults
    n = config.n_frames
    nj = n * N_JOINTS
    pose = session.poses[place.name]
    phase = 0 if place.name == config.rig.reference_name else int(rng.integers(0, int(1e9 / config.rate_hz)))
    bias = rng.standard_normal((N_JOINTS, 3)) * fc.bias_sigma_m
    unit = skip_normal(rng, nj * 3)
    shared = skip_normal(rng, n * len(fm.NOISE_GROUPS) * 3)
    r_kind, r_scale, r_state = (skip_uniform(rng, nj) for _ in range(3))
    r_off = skip_normal(rng, nj * 3)
    edge, runs = _geometry(session, pose, phase)
    pieces = Pieces.empty()
    if fc.occlusion:
        pieces = _pieces(config, runs, rng, (r_kind, r_scale, r_state, r_off))
    sd = skip_uniform(rng, nj)
    sdir = skip_normal(rng, nj * 3)
    sl, ss = skip_uniform(rng, nj), skip_uniform(rng, nj)
    mean_edge = float(np.mean(edge))
    swap_eps = fm.episodes(rng, n, config.rate_hz, fc.leg_swap_rate_per_s * mean_edge, fc.leg_swap_duration_s)
    swap_on = fc.leg_swap and mean_edge >= fc.leg_swap_min_edge_on
    lost_eps = fm.episodes(rng, n, config.rate_hz, fc.body_lost_rate_per_s, fc.body_lost_duration_s)
    passers = _passers(session, pose, phase, rng)
    drop = skip_uniform(rng, n)
    offset, drift, jitter = clock(config, rng)
    jit = skip_normal(rng, n)
    device_epoch = int(rng.integers(10**9, 10**12))
    return SensorPlan(
        si=si, place=place, pose=pose, phase=phase, bias=bias,
        streams=Streams(unit, shared, sd, sdir, sl, ss, drop, jit), pieces=pieces,
        swap=swap_eps if swap_on else None,
        mirrored=bool(fc.mirror and facing_angle_deg(place) > fc.mirror_min_azimuth_deg),
        lost_eps=lost_eps, passers=passers, n_slots=_slots(config, passers, drop),
        offset=offset, drift=drift, jitter=jitter, device_epoch=device_epoch)


def _geometry(session: Session, pose: RigidTransform, phase: int
              ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Chunk by chunk over the session: (the pelvis edge-on score float64 (n, 1), the runs of
    joints hidden by the subject's own body as (joint, start, stop) in joint-then-start order)."""
    config = session.config
    fc = config.faults
    n = config.n_frames
    c = pose.translation
    inv = pose.inverse()
    drift_scale, _ = fm.occlusion_tables()
    which = np.nonzero(drift_scale > 0)[0]
    edge = np.empty((n, 1))
    cols, starts, stops = [], [], []
    for f0, f1 in chunk_bounds(n, session.chunk_frames):
        world = session.walker.joints((frame_grid(f0, f1, config.rate_hz) + phase) * 1e-9)
        edge[f0:f1] = fm.edge_on(c, world, np.array([J["SpineBase"]]))
        if not fc.occlusion:
            continue
        missing = ~in_view(inv.apply(world), config.rig)
        hidden = fm.hidden_mask(c, world, session.walker.subject.height_m, fc.occlusion_margin_m, which) & ~missing
        col, start, stop = fm.runs(hidden)
        cols.append(col)
        starts.append(start + f0)
        stops.append(stop + f0)
    if not cols:
        z = np.zeros(0, dtype=np.intp)
        return edge, (z, z, z)
    return edge, _join_runs(np.concatenate(cols), np.concatenate(starts), np.concatenate(stops))


def _join_runs(col: np.ndarray, start: np.ndarray, stop: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs found chunk by chunk, joined where one chunk's run goes on in the next, in
    ``fm.runs``' order (joint, then start)."""
    o = np.lexsort((start, col))
    col, start, stop = col[o], start[o], stop[o]
    if col.size == 0:
        return col, start, stop
    joins = (col[1:] == col[:-1]) & (start[1:] == stop[:-1])
    first = np.concatenate([[True], ~joins])
    heads = np.flatnonzero(first)
    tails = np.concatenate([heads[1:] - 1, [col.size - 1]])
    return col[heads], start[heads], stop[tails]


def _pieces(config: SimConfig, runs: tuple[np.ndarray, np.ndarray, np.ndarray], rng: np.random.Generator,
            draws: tuple[np.random.Generator, ...]) -> Pieces:
    """The hidden runs cut into episodes (draws from ``rng``) and each piece's kind, from the
    per-piece streams ``draws`` (kind, scale, state uniform; offset normal), as the
    whole-session simulation indexes them: by piece number."""
    fc = config.faults
    col, start, stop = fm.split_runs(rng, *runs, fc.occlusion_episode_s * config.rate_hz)
    m = min(col.size, config.n_frames * N_JOINTS)
    col, start, stop = col[:m], start[:m], stop[:m]
    g_kind, g_scale, g_state, g_off = draws
    r_kind = g_kind.random(m)
    r_scale = g_scale.uniform(0.0, 1.0, m)
    r_state = g_state.random(m)
    r_off = g_off.standard_normal((m, 3)) * 0.02
    _, may_snap = fm.occlusion_tables()
    snap = (r_kind < fc.snap_probability) & may_snap[col]
    lost = (~snap) & (r_kind > 1.0 - fc.not_tracked_probability)
    tracked = r_state < fc.inferred_reported_tracked
    return Pieces(col, start, stop, snap, lost, tracked, r_scale, r_off)


def _passers(session: Session, pose: RigidTransform, phase: int, rng: np.random.Generator) -> list[Passer]:
    """The passers-by as this sensor reports them (with noise), where their pelvis is in view."""
    config = session.config
    fc = config.faults
    inv = pose.inverse()
    out = []
    for e, (a, b, pw, first) in enumerate(session.passers):
        world = pw.joints((frame_grid(a, b, config.rate_hz) + phase) * 1e-9)
        cam = inv.apply(world)
        cam = cam + rng.standard_normal(cam.shape) * fc.noise_sigma_m * fc.noise
        vis = in_view(cam[:, J["SpineBase"]], config.rig)
        cam[~in_view(cam, config.rig)] = np.nan
        out.append(Passer(a, b, world, cam, vis, first, KINECT_ID_BASE + 1000 + e, pw.subject.height_m))
    return out


def _slots(config: SimConfig, passers: list[Passer], drop: np.random.Generator) -> int:
    """2 when some kept frame shows a passer-by, else 1 (the drop draws of their frames, read
    from a copy of the drop stream ``drop``)."""
    fc = config.faults
    for p in passers:
        kept = np.ones(p.b - p.a, dtype=bool)
        if fc.drops:
            g = fork(drop)
            g.bit_generator.advance(p.a)  # type: ignore[attr-defined]
            kept = ~(g.random(p.b - p.a) < fc.drop_rate)
        if (kept & p.vis).any():
            return 2
    return 1


def passers_by(config: SimConfig, rng: np.random.Generator) -> list[tuple[int, int, Walker, bool]]:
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
