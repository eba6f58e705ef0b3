"""SeriesAcc.merge: a chunk accumulated from empty (every point kept) and folded in equals that
chunk added to the running accumulator, bit for bit, decimation included (a 64-point decimator
that halves many times over a 40 s analytic walk in 5 s chunks)."""

from __future__ import annotations

import sys

import numpy as np

from kinlog.joints import KINECT_V2
from kinlog.report.series_acc import SeriesAcc
from kinlog.stages.chunks import plan_chunks
from kinlog.testing.walker import Walker
from kinlog.types import Skeletons


def _windows(seed: int) -> list:
    w = Walker(duration_s=40.0, stride_s=1.1, phase_wobble_rad=0.6)
    t = w.t_ns()
    pos = w.body_positions() + np.random.default_rng(seed).normal(0.0, 0.01, (len(t), len(KINECT_V2), 3))
    pos[np.random.default_rng(seed + 1).random(pos.shape[:2]) < 0.05] = np.nan  # some joints missing
    sk = Skeletons.from_positions("kinect1", t, pos, "kinect1", KINECT_V2)
    out = []
    for c in plan_chunks(int(t[0]), int(t[-1]), 5.0, lead_s=2.0, trail_s=1.0):
        lo, hi = np.searchsorted(t, c.read_start_ns), np.searchsorted(t, c.read_stop_ns)
        out.append((sk.take(slice(lo, hi)), c))
    return out


def _state(acc: SeriesAcc) -> list:
    assert acc.bones is not None and acc.dec is not None
    out = [acc.bone_names, acc.n_valid, acc.n_joint_frames, acc.n_frames, dict(acc.sources), acc.notes,
           acc.dec.t_ns, *acc.dec.values.values(), *(np.concatenate(acc.strikes[s]) for s in ("left", "right")),
           *(np.concatenate(acc.rom[s]) for s in ("left", "right"))]
    for m in (acc.bones, acc.knee, acc.step):
        out += [m.n, m.mean, m.m2]
    for s in ("left", "right"):
        out += [acc.cycles[s].s1, acc.cycles[s].s2, acc.cycles[s].k]
    for tb in acc.tables:
        out += [tb.side, tb.start_ns, tb.end_ns, *tb.values.values(), tb.notes]
    return out


def test_merge_equals_add_bit_for_bit() -> None:
    wins = _windows(11)
    assert len(wins) == 8
    seq, folded = SeriesAcc("m", KINECT_V2, dec_points=64), SeriesAcc("m", KINECT_V2, dec_points=64)
    for sk, c in wins:
        seq.add(sk, c)
        part = SeriesAcc("m", KINECT_V2, dec_points=sys.maxsize)
        part.add(sk, c)
        assert part.dec is not None and len(part.dec.t_ns) == len(sk.take(c.core_slice(sk.t_ns)).t_ns)  # every point
        folded.merge(part)
    assert seq.dec is not None and len(seq.dec.t_ns) <= 64 and seq.n_frames == sum(
        len(sk.t_ns[c.core_slice(sk.t_ns)]) for sk, c in wins)
    assert sum(len(v) for v in seq.strikes["left"]) >= 20  # a real gait: ~36 strides per foot
    a, b = _state(seq), _state(folded)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
        else:
            assert x == y or (x != x and y != y)
