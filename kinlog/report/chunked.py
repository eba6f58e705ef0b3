"""The report of a session longer than one chunk: every file read a time window at a time.

``build_chunked(session_dir, chunk_s)`` plans the session's chunks (``kinlog.stages.chunks``:
cores of ``chunk_s`` seconds tiling the session, each read with ``LEAD_S`` before and
``TRAIL_S`` after), reads each chunk's window of every file (clean, clean.initial, aligned,
aligned.initial, fused and its weights, the baselines, the truth), adds what its core
contributes to small accumulators, and drops the chunk before reading the next: peak memory
is one chunk's arrays plus the accumulators, whatever the session's length.

What combines exactly (up to float rounding) and what does not: ``kinlog.report.series_acc``
for a series' measures; here, exact: outlier shares and the unusable joints (counts), the joint
RMSE against the truth and every truth outlier score (sums of squares, counts); approximate:
the leave-one-sensor-out error (each chunk's fusion without a sensor sees ``LEAD_S`` of the
past, the whole-session one all of it: the fusion's causal windows and variance schedule
restart), the clock-offset error (the truth's clock fit uses each chunk's stamps), anything
the per-chunk walking axes and heel strikes enter. Not computed: the ``reference`` section (an
external reference is aligned over the whole session; ``chunk_s = 0`` computes it).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import InputError, KinlogError
from kinlog.io import Recording, read_calibrations, read_fused, read_skeletons, read_truth, read_weights
from kinlog.layout import ALIGNED, ALIGNED_INITIAL, BASELINES, CLEAN, CLEAN_INITIAL, FUSED, RAW
from kinlog.metrics import truth as tm
from kinlog.report.build import heel_strikes_of
from kinlog.report.decimate import MAX_LINE_POINTS, Decimator
from kinlog.report.series_acc import SeriesAcc
from kinlog.stages.chunks import FAR_CLOCKS_S, Chunk, plan_chunks
from kinlog.types import Skeletons, Truth

LEAD_S = 12.0  # > the fusion's 10 s causal windows, > a stride
TRAIL_S = 5.0  # > the longest stride (2.5 s) and the gait filters' edge effects


def _recordings(sdir: Path, names: tuple[str, ...]) -> list[Recording]:
    out = []
    for name in names:
        p = sdir / name
        if p.exists():
            try:
                out.append(Recording(p))
            except KinlogError:
                continue
    return out


def session_span(sdir: Path, names: tuple[str, ...] = (FUSED, ALIGNED, CLEAN, CLEAN_INITIAL, RAW)
                 ) -> tuple[int, int] | None:
    """(first, last) log time, int64 ns, over the files ``names`` of the session (summaries
    only); None when none can be opened or holds a message."""
    spans = [(rec.start_ns, rec.end_ns) for rec in _recordings(sdir, names) if rec.message_count]
    if not spans:
        return None
    return min(a for a, _ in spans), max(b for _, b in spans)


def host_clocks_far(sdir: Path, start_ns: int) -> bool:
    """Whether a channel of raw.mcap, clean.mcap or clean.initial.mcap (host clocks) starts more
    than ``FAR_CLOCKS_S`` from ``start_ns`` (the reference timeline): a window of the reference
    timeline is then not the same window of those files."""
    far = FAR_CLOCKS_S * 1e9
    return any(abs(ch.start_ns - start_ns) > far for rec in _recordings(sdir, (RAW, CLEAN, CLEAN_INITIAL))
               for ch in rec.channels.values() if ch.count)


@dataclass
class Windows:
    """One chunk's window of every readable file (None: missing or unreadable)."""

    clean: dict[str, Skeletons] | None = None
    initial: dict[str, Skeletons] | None = None
    aligned: dict[str, Skeletons] | None = None
    aligned_initial: dict[str, Skeletons] | None = None
    fused: Skeletons | None = None
    weights: Any = None
    baselines: dict[str, Skeletons] = field(default_factory=dict)
    truth: Truth | None = None


FILE_NAMES = (RAW, CLEAN, ALIGNED, FUSED, CLEAN_INITIAL, ALIGNED_INITIAL) + tuple(n for n, _, _ in BASELINES.values())


class Reader:
    """Reads chunk windows of a session's files; a file that fails once is listed in
    ``missing`` (as the whole-session report lists it) and not read again."""

    def __init__(self, sdir: Path) -> None:
        self.sdir = sdir
        self.missing: list[str] = []
        self.broken: set[str] = set()
        self.fused_method = ""
        self._open: dict[str, Recording] = {}  # each file opened (summary, checks) once, not once per chunk
        for name in FILE_NAMES:
            if not (sdir / name).exists():
                self.missing.append(f"{name}: file not found")
                self.broken.add(name)

    def open_all(self) -> None:
        """Open every file that opens (a worker forked after this inherits them, checked once);
        one that fails is left to the first read, which reports it as before."""
        for name in FILE_NAMES:
            if name not in self.broken:
                try:
                    self.rec(name)
                except KinlogError:
                    continue

    def rec(self, name: str) -> Recording:
        """The session's file ``name``, opened once (raises what ``Recording`` raises)."""
        if name not in self._open:
            self._open[name] = Recording(self.sdir / name)
        return self._open[name]

    def _get(self, name: str, what: str, fn: Callable[[], Any]) -> Any:
        if name in self.broken:
            return None
        try:
            return fn()
        except InputError as err:
            self.missing.append(str(err))
        except KinlogError as err:
            self.missing.append(f"{what}: {err}")
        self.broken.add(name)
        return None

    def _read(self, name: str, fn: Callable[..., Any], *args: Any, window: tuple[int, int]) -> Any:
        return fn(self.rec(name), *args, window=window)

    def read(self, chunk: Chunk) -> Windows:
        w, r = chunk.window, self._read
        out = Windows()
        out.clean = self._get(CLEAN, CLEAN, functools.partial(r, CLEAN, read_skeletons, "clean", window=w))
        out.initial = self._get(CLEAN_INITIAL, CLEAN_INITIAL,
                                functools.partial(r, CLEAN_INITIAL, read_skeletons, "clean", window=w))
        out.aligned = self._get(ALIGNED, ALIGNED, functools.partial(r, ALIGNED, read_skeletons, "aligned", window=w))
        out.aligned_initial = self._get(ALIGNED_INITIAL, ALIGNED_INITIAL,
                                        functools.partial(r, ALIGNED_INITIAL, read_skeletons, "aligned", window=w))
        got = self._get(FUSED, FUSED, functools.partial(r, FUSED, read_fused, window=w))
        if got is not None:
            out.fused, self.fused_method = got[0], got[1]
        if out.fused is not None and out.fused.n_frames:  # read_weights of no message fails to decode
            out.weights = self._get(FUSED + "#weights", f"{FUSED} /fused/weights",
                                    functools.partial(r, FUSED, read_weights, window=w))
        for m, (name, _, _) in BASELINES.items():
            got = self._get(name, name, functools.partial(r, name, read_fused, window=w))
            if got is not None:
                out.baselines[m] = got[0]
        out.truth = self._get(RAW + "#truth", f"{RAW} /truth", functools.partial(r, RAW, read_truth, window=w))
        return out


def plan(sdir: Path, chunk_s: float) -> list[Chunk]:
    """The session's chunks: one when it is no longer than ``chunk_s``, or when its host clocks
    are far from the reference timeline (``host_clocks_far``; the whole-session report then)."""
    span = session_span(sdir)
    if span is None:
        raise InputError(f"{sdir}: no readable raw.mcap, clean.mcap, aligned.mcap or fused.mcap")
    ref = session_span(sdir, (FUSED,)) or session_span(sdir, (ALIGNED,))
    if ref is not None and host_clocks_far(sdir, ref[0]):
        chunk_s = 0.0
    return plan_chunks(span[0], span[1], chunk_s, lead_s=LEAD_S, trail_s=TRAIL_S)


def common_strikes(win: Windows) -> dict[str, np.ndarray] | None:
    """``build._common_strikes`` of one window: heel strikes of the kinlog fusion (else RO+AF, RO+AWF)."""
    for sk in (win.fused, win.baselines.get("RO+AF"), win.baselines.get("RO+AWF")):
        if sk is None or sk.n_frames == 0:
            continue
        hs = heel_strikes_of(sk)
        if all(len(v) >= 4 for v in hs.values()):
            return hs
    return None


@dataclass
class SquareSum:
    """Sum of squares and count of finite values (an RMS that combines exactly)."""

    s: float = 0.0
    n: int = 0

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        self.s += float((v**2).sum())
        self.n += int(v.size)

    def merge(self, other: SquareSum) -> None:
        """Add ``other``'s sum and count (as ``add`` of its values would, up to the order of the sum)."""
        self.s += other.s
        self.n += other.n

    def rms(self) -> float:
        return float(np.sqrt(self.s / self.n)) if self.n else float("nan")


def core_of(sk: Skeletons, chunk: Chunk) -> Skeletons:
    """The core's frames of a series read over ``chunk.window``."""
    return sk.take(chunk.core_slice(sk.t_ns))


def rmse_sums(truth: Truth, sk: Skeletons, clock_sensor: str, frame: str, acc: SquareSum,
              mirrored: np.ndarray | None = None) -> bool:
    """Add the joint errors of ``sk`` (a core) against the truth to ``acc``; False when the truth
    has no pose of ``frame`` or another joint set (``build._rmse_vs_truth``)."""
    if frame not in truth.poses:
        return False
    tr = tm.truth_in_frame(truth, clock_sensor, sk.t_ns, frame)
    if tr.shape[1] != sk.n_joints:
        return False
    if mirrored is not None and mirrored.any():
        tr[mirrored] = tr[mirrored][:, sk.joint_set.mirror]
    acc.add(tm.joint_errors(sk, tr))
    return True


@dataclass
class Stamps:
    """Per sensor the host and true stamps of the truth's labelled frames and the cleaned
    frames' host stamps, kept whole (8 bytes a frame) for the clock-offset error."""

    host: dict[str, list[np.ndarray]] = field(default_factory=dict)
    true: dict[str, list[np.ndarray]] = field(default_factory=dict)
    clean: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def add(self, truth: Truth, chunk: Chunk, clean: dict[str, Skeletons] | None) -> None:
        for s, h in truth.host_t_ns.items():
            keep = chunk.core(h)
            self.host.setdefault(s, []).append(h[keep])
            self.true.setdefault(s, []).append(truth.true_t_ns[s][keep])
        for s, sk in (clean or {}).items():
            self.clean.setdefault(s, []).append(sk.t_ns[chunk.core_slice(sk.t_ns)])

    def truth(self, like: Truth) -> Truth:
        """A Truth holding only ``like``'s poses and clocks and the whole stamps (no joints)."""
        def cat(d: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
            return {s: np.concatenate(v) for s, v in d.items()}

        return Truth(np.zeros(0, np.int64), np.zeros((0, like.world.shape[1], 3)), like.poses, like.clock_offset_ns,
                     like.clock_drift, {}, {}, cat(self.true), cat(self.host), like.joint_set)

    def clean_host(self, s: str) -> np.ndarray | None:
        return np.concatenate(self.clean[s]) if s in self.clean else None


def weights_decimator(win: Windows, chunk: Chunk, dec: Decimator | None, js: Any,
                      max_points: int = MAX_LINE_POINTS) -> Decimator | None:
    """Add a window's fusion weights (``build.weight_lines_of`` of its core) to ``dec`` (made
    with ``max_points`` when None)."""
    from kinlog.metrics.weights import weight_lines_of
    from kinlog.types import FusionWeights

    w = win.weights
    if w is None or w.weights.size == 0:
        return dec
    sl = chunk.core_slice(w.t_ns)
    if sl.stop <= sl.start:
        return dec
    t, sensors, mean, knee = weight_lines_of(FusionWeights(w.sensors, w.t_ns[sl], w.weights[sl], w.variances[sl]), js)
    vals = {f"mean:{s}": mean[:, i] for i, s in enumerate(sensors)}
    if knee is not None:
        vals.update({f"knee:{s}": knee[:, i] for i, s in enumerate(sensors)})
    if dec is None:
        dec = Decimator(list(vals), max_points)
    dec.add(t, vals)
    return dec


def weight_lines_from(dec: Decimator | None) -> Any:
    """``build.WeightLines`` of a weights decimator (None without weights)."""
    if dec is None:
        return None
    sensors = tuple(n[5:] for n in dec.names if n.startswith("mean:"))
    mean = np.stack([dec.values[f"mean:{s}"] for s in sensors], axis=1)
    knee = (np.stack([dec.values[f"knee:{s}"] for s in sensors], axis=1)
            if all(f"knee:{s}" in dec.values for s in sensors) else None)
    return dec.t_ns, sensors, mean, knee


def new_acc(name: str, sk: Skeletons | None, accs: dict[str, SeriesAcc],
            dec_points: int = MAX_LINE_POINTS) -> SeriesAcc | None:
    """The accumulator of ``name`` (made on first sight of its series, its decimator of
    ``dec_points``)."""
    if sk is None:
        return accs.get(name)
    if name not in accs:
        accs[name] = SeriesAcc(name, sk.joint_set, dec_points=dec_points)
    return accs[name]


def read_calibrations_once(sdir: Path, reader: Reader) -> Any:
    """The calibrations of aligned.mcap (small; read whole), None when unreadable."""
    return reader._get(ALIGNED + "#calibration", f"{ALIGNED} /calibration",
                       lambda: read_calibrations(reader.rec(ALIGNED)))
