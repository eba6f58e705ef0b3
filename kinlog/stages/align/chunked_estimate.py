"""What align estimates over a whole long session, with bounded memory (the first passes of
:func:`kinlog.stages.align.chunked.align_chunked`).

A session longer than ``AlignParams.chunk_s`` is never held whole. Its global quantities come
from passes over time chunks that keep only what the estimators need:

1. **subsample**: every k-th frame of each sensor (at most ``FIT_FRAMES`` per sensor) and every
   timestamp (8 bytes a frame): the reference choice and the absolute mirror scores are taken
   on the subsample (identical to the whole session's when k = 1, i.e. up to ``FIT_FRAMES``
   frames), the input checks on every timestamp.
2. **clocks**: chunks of at least ``timesync.global_span_s`` (the span the whole-session
   search takes its global peak from); the first is searched as the whole session is
   (coarse lags, chaining, given clocks); each later one is searched narrowly
   (``fine_window_s``) around the offset predicted from the windows so far; the windowed
   offsets whose centres fall in each chunk's core are pooled and fitted once
   (:func:`.timesync.fit_offsets`: alias rejection, offset and drift).
3. **fit subsample**: every k-th reference frame with every sensor resampled onto it (given
   the clocks, resampling is local: exactly the whole session's values there); the relative
   mirror check and the rigid transforms are fitted on it (:func:`.transforms.fit_all`, which
   keeps at most ``rigid.max_pairs`` pairs anyway), then refitted after rounds of leg-swap
   checks on the same subsample (on the reference's frames, where the whole session checks
   each sensor's own frames; the leg swaps written are found per chunk when applying).

Memory: bounded by the longest chunk (``max(chunk_s, global_span_s)`` plus overlap) and the
subsamples, plus the timestamps.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kinlog.errors import EmptyInputError, SchemaError, StageError
from kinlog.stages.align.facing import leg_joints, leg_swap_frames, relabel
from kinlog.stages.align.params import AlignParams
from kinlog.stages.align.reference import ReferenceChoice
from kinlog.stages.align.resample import resample
from kinlog.stages.align.rigid import RigidFit
from kinlog.stages.align.timesync import ClockFit, WindowSpan, estimate_clock, fit_offsets
from kinlog.stages.align.transforms import fit_all
from kinlog.stages.chunks import Chunk, plan_chunks
from kinlog.types import Calibration, Correction, Reason, RigidTransform, Skeletons, TrackingState

log = logging.getLogger(__name__)

FIT_FRAMES = 12_000  # frames per sensor kept for the subsampled estimates (~6.7 min at 30 Hz)
Reader = Callable[[tuple[int, int]], dict[str, Skeletons]]


@dataclass(frozen=True)
class Source:
    """A session's cleaned skeletons, read a time window at a time.

    Attributes:
        read: window (start_ns, stop_ns) of log time -> sensor -> Skeletons logged in it (own
            clock and frame; every sensor of the session, 0 frames where none).
        start_ns, end_ns: the first and last log time of the session, ns.
        n_frames: sensor -> its number of frames in the session.
    """

    read: Reader
    start_ns: int
    end_ns: int
    n_frames: dict[str, int]


def step_of(n: int, budget: int | None = None) -> int:
    """Keep every k-th of ``n`` frames so that at most ``budget`` (default ``FIT_FRAMES``)
    remain: k >= 1."""
    return max(1, -(-int(n) // (budget or FIT_FRAMES)))


@dataclass
class Subsample:
    """Pass 1: each sensor's every k-th frame (sensor -> Skeletons) and all its timestamps."""

    frames: dict[str, Skeletons]
    t_ns: dict[str, np.ndarray]


def subsample(src: Source, chunks: list[Chunk]) -> Subsample:
    """Pass 1 over ``chunks`` (cores only, no overlap). Raises EmptyInputError for a sensor
    with < 2 frames, SchemaError for mixed joint sets, StageError for timestamps that do not
    increase."""
    parts: dict[str, list[Skeletons]] = {}
    times: dict[str, list[np.ndarray]] = {}
    like: dict[str, Skeletons] = {}
    for ch in chunks:
        for s, sk in src.read((ch.start_ns, ch.stop_ns)).items():
            sk = sk.take(ch.core_slice(sk.t_ns))
            k = step_of(src.n_frames.get(s, sk.n_frames))
            done = sum(p.size for p in times.get(s, []))
            first = (-done) % k  # every k-th frame of the whole session
            parts.setdefault(s, []).append(sk.take(slice(first, None, k)))
            times.setdefault(s, []).append(sk.t_ns.copy())
            if sk.n_frames or s not in like:
                like[s] = like[s] if s in like and like[s].n_frames else sk
    if not parts:
        raise EmptyInputError("align: no sensors to align")
    frames = {s: Skeletons.concat(p, like[s]) for s, p in parts.items()}
    t_ns = {s: np.concatenate(v) for s, v in times.items()}
    names = {sk.joint_set.name for sk in frames.values()}
    if len(names) > 1:
        raise SchemaError(f"align: the sensors' joint sets differ ({', '.join(sorted(names))}); kinlog aligns "
                          "sensors of one joint set: process them as separate sessions")
    for s, t in t_ns.items():
        if t.size < 2:
            raise EmptyInputError(f"{s}: {t.size} frames, nothing to align")
        if np.any(np.diff(t) <= 0):
            raise StageError(f"{s}: timestamps are not strictly increasing")
    return Subsample(frames, t_ns)


def oriented(data: dict[str, Skeletons], mirrored: dict[str, bool]) -> dict[str, Skeletons]:
    """The sensors with the mirrored ones relabelled (``js.mirror``); a sensor without frames in
    the window gets the others' joint set (a reader cannot know it from no frames)."""
    js = next((sk.joint_set for sk in data.values() if sk.n_frames), None)
    out = {}
    for s, sk in data.items():
        if sk.n_frames == 0 and js is not None and sk.joint_set.name != js.name:
            n = len(js)
            sk = sk.with_(positions=np.zeros((0, n, 3)), valid=np.zeros((0, n), dtype=bool),
                          reason=np.zeros((0, n), dtype=np.uint8), state=np.zeros((0, n), dtype=np.uint8), joint_set=js)
        out[s] = relabel(sk, sk.joint_set.mirror, None, Correction.MIRRORED) if mirrored.get(s) else sk
    return out


def clock_chunks(src: Source, params: AlignParams) -> list[Chunk]:
    """The chunks clocks are estimated over: at least ``timesync.global_span_s`` long, read
    with a window's length of overlap on both sides (windows straddling the cores)."""
    ts = params.timesync
    over = ts.window_s + ts.half_window_s
    return plan_chunks(src.start_ns, src.end_ns, max(params.chunk_s, ts.global_span_s), lead_s=over, trail_s=over)


def estimate_clocks(src: Source, sensors: list[str], mirrored: dict[str, bool], params: AlignParams,
                    calibrations: dict[str, Calibration] | None, use_calibration_clocks: bool,
                    t_ns: dict[str, np.ndarray]) -> dict[str, ClockFit]:
    """Pass 2: every sensor's clock (module docstring); sensors: the reference first; t_ns:
    every sensor's timestamps. Raises StageError as :func:`kinlog.stages.align.session._clocks`."""
    from kinlog.stages.align.session import _clocks  # the first chunk is searched as a whole session is

    chunks = clock_chunks(src, params)
    ref = sensors[0]
    first = oriented(src.read(chunks[0].window), mirrored)
    clocks = _clocks(first, sensors, params, calibrations, use_calibration_clocks)
    del first
    pooled = {s: _core_windows(c, chunks[0]) for s, c in clocks.items() if c.method == "xcorr"}
    ts = params.timesync
    for ch in chunks[1:] if pooled else ():  # given or assumed clocks: nothing more to read
        data = oriented(src.read(ch.window), mirrored)
        for s in pooled:
            if data[s].n_frames < 2 or data[ref].n_frames < 2:
                continue
            wt, wo = pooled[s]
            centre = _predict(wt, wo, 0.5 * (ch.start_ns + ch.stop_ns)) if wt.size else clocks[s].offset_ns / 1e9
            try:
                c = estimate_clock(data[ref], data[s], ts, max_gap_s=params.resample.max_gap_s, center_s=centre,
                                   half_s=ts.fine_window_s)
            except StageError as err:
                log.info("%s: no clock windows in the chunk at %.0f s (%s)", s, (ch.start_ns - src.start_ns) / 1e9, err)
                continue
            nt, no = _core_windows(c, ch)
            pooled[s] = np.concatenate([wt, nt]), np.concatenate([wo, no])
    origin = int(t_ns[ref][0])
    span = WindowSpan(min(ts.window_s, (int(t_ns[ref][-1]) - origin) / 1e9), 1.0 / ts.signal_rate_hz,
                      (int(t_ns[ref][-1]) - origin) / 1e9)
    for s, (wt, wo) in pooled.items():
        clocks[s] = _pooled_clock(clocks[s], wt, wo, origin, int(t_ns[s][0]), span, params)
    return clocks


def _core_windows(c: ClockFit, ch: Chunk) -> tuple[np.ndarray, np.ndarray]:
    """A chunk's windowed offsets whose centres (in reference time) fall in its core: (centres,
    sensor host time, ns; offsets host - reference, ns), float64 each."""
    t_ref = c.window_t_ns - c.window_offset_ns
    keep = ch.core(t_ref)
    return c.window_t_ns[keep].astype(np.float64), c.window_offset_ns[keep].astype(np.float64)


def _predict(wt: np.ndarray, wo: np.ndarray, at_ns: float) -> float:
    """The offset (s) at log time ``at_ns`` from windows so far (centres and offsets, ns): a
    line through the last 40 when they span >= 30 s, else their median."""
    tt, oo = wt[-40:], wo[-40:]
    if tt.size >= 3 and tt[-1] - tt[0] >= 30e9:
        a, b = np.polyfit((tt - tt[-1]) / 1e9, oo, 1)
        return float(a * (at_ns - tt[-1]) / 1e9 + b) / 1e9
    return float(np.median(oo)) / 1e9


def _pooled_clock(first: ClockFit, wt: np.ndarray, wo: np.ndarray, origin: int, t0_ns: int, span: WindowSpan,
                  params: AlignParams) -> ClockFit:
    """The clock fitted to every chunk's windows (centres ``wt`` host ns, offsets ``wo`` ns);
    the peak figures (and the offset when too few windows) from the first chunk's search."""
    lag0 = first.offset_ns / 1e9
    offset_s, offset_std, drift, drift_std, wt_s, wo_s = fit_offsets(
        (wt - origin) / 1e9, wo / 1e9, lag0, (t0_ns - origin) / 1e9, span, params.timesync)
    return dataclasses.replace(
        first, offset_ns=int(round(offset_s * 1e9)), drift=drift, t0_ns=t0_ns, offset_std_ns=offset_std * 1e9,
        drift_std=drift_std, window_t_ns=np.round(wt_s * 1e9).astype(np.int64) + origin,
        window_offset_ns=np.round(wo_s * 1e9).astype(np.int64))


def fit_subsample(src: Source, chunks: list[Chunk], sensors: list[str], mirrored: dict[str, bool],
                  clocks: dict[str, ClockFit], max_gap_s: float, n_ref: int) -> dict[str, Skeletons]:
    """Pass 3: every k-th reference frame (at most ``FIT_FRAMES``; k from the reference's
    ``n_ref`` frames) with every sensor resampled onto it, own frames; sensor -> Skeletons.
    ``chunks``: the apply plan (windows wide enough for the interpolation)."""
    ref = sensors[0]
    k = step_of(n_ref)
    parts: dict[str, list[Skeletons]] = {s: [] for s in sensors}
    done = 0
    for ch in chunks:
        data = oriented(src.read(read_window(ch, clocks, sensors, max_gap_s)), mirrored)
        rt = data[ref].t_ns[ch.core_slice(data[ref].t_ns)]
        pick = rt[(-done) % k::k]
        done += rt.size
        for s in sensors:
            parts[s].append(resample_onto(data[s], pick, clocks[s], max_gap_s, exact=(s == ref)))
    return {s: Skeletons.concat(p) for s, p in parts.items()}


def resample_onto(sk: Skeletons, ref_t: np.ndarray, clock: ClockFit, max_gap_s: float, *,
                  exact: bool = False) -> Skeletons:
    """:func:`.resample.resample` of a chunk's frames; the reference (``exact``) takes its frames
    at ``ref_t`` as they are; a sensor with no frame in the chunk is missing there."""
    if exact:
        return sk.take(np.searchsorted(sk.t_ns, ref_t))
    if sk.n_frames == 0:
        return missing_like(sk, ref_t)
    return resample(sk, ref_t, clock, max_gap_s)


def missing_like(sk: Skeletons, ref_t: np.ndarray) -> Skeletons:
    """A sensor with no frame in a chunk, on the reference times ``ref_t``: every joint missing
    (``Reason.MISSING``, NOT_TRACKED)."""
    m, nj = ref_t.size, sk.n_joints
    return sk.with_(t_ns=np.asarray(ref_t, dtype=np.int64).copy(), positions=np.full((m, nj, 3), np.nan),
                    valid=np.zeros((m, nj), dtype=bool), reason=np.full((m, nj), Reason.MISSING, dtype=np.uint8),
                    state=np.full((m, nj), TrackingState.NOT_TRACKED, dtype=np.uint8),
                    correction=np.zeros(m, dtype=np.uint8), body_id=np.zeros(m, dtype=np.uint64))


def read_window(ch: Chunk, clocks: dict[str, ClockFit], sensors: list[str], lead_s: float) -> tuple[int, int]:
    """The log-time window holding every sensor's frames within ``lead_s`` of the chunk's core
    (each sensor's core mapped onto its own host clock), ns."""
    lead = int(round(lead_s * 1e9)) + 1
    lo, hi = ch.start_ns - lead, ch.stop_ns + lead
    for s in sensors:
        h = clocks[s].to_host_rel(np.array([ch.start_ns, ch.stop_ns], dtype=np.int64)) + clocks[s].t0_ns
        lo, hi = min(lo, int(np.floor(h[0])) - lead), max(hi, int(np.ceil(h[1])) + lead)
    return lo, hi


def choose(sub: Subsample, reference: str, calibrations: dict[str, Calibration] | None) -> ReferenceChoice:
    """The reference (``session._reference_choice``) on the subsample."""
    from kinlog.stages.align.session import _reference_choice

    return _reference_choice(sub.frames, reference, calibrations)


def refit_after_leg_swaps(rs: dict[str, Skeletons], sensors: list[str], fitted: tuple[dict, dict, dict],
                          params: AlignParams, given: dict[str, RigidTransform], given_method: dict[str, str],
                          ) -> tuple[dict[str, RigidTransform], dict[str, RigidFit], dict[str, str]]:
    """The whole-session path's refits after its leg-swap rounds, on the fit subsample: each
    sensor's legs (in the reference frame) against the other sensors' consensus at the same
    reference frames (:func:`.facing.leg_swap_frames`), the swapped frames relabelled in ``rs``
    (in place) and the sensors that changed refitted. fitted: (transforms, fits, methods) of
    :func:`.transforms.fit_all`; returns them after the rounds."""
    from kinlog.stages.align.session import leg_consensus

    transforms, fits, methods = fitted
    ref = sensors[0]
    fp = params.facing
    js = rs[ref].joint_set
    legs = leg_joints(js)
    rounds = fp.leg_swap_rounds if fp.detect_leg_swaps and len(sensors) >= 3 else 0
    for _ in range(rounds):
        dirty: set[str] = set()
        for s, cons in leg_consensus(rs, sensors, transforms, legs):
            full = np.full(rs[s].positions.shape, np.nan)
            full[:, legs] = cons
            swap = leg_swap_frames(transforms[s].apply(rs[s].positions), rs[s].valid, full, js, fp.leg_swap_margin_m,
                                   fp.leg_swap_ratio)[0]
            if swap.any():
                rs[s] = relabel(rs[s], js.leg_mirror, swap, Correction.LEG_SWAP)
                dirty.add(s)
        if not dirty:
            break
        keep = {} if ref in dirty else {s: (transforms[s], fits[s], methods[s]) for s in fits
                                        if s not in dirty and "-via:" not in methods[s]}
        transforms, fits, methods = fit_all(rs, ref, sensors, params.rigid, given, given_method, keep)
    return transforms, fits, methods
