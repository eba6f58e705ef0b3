"""Gait-phase template detector (beyond the paper): slow deviations from a joint's usual path.

On a treadmill every joint, seen from the pelvis, traces nearly the same loop in every stride.
An occluded joint the Kinect infers can drift smoothly off that loop (no velocity spike, one
dense K-means cluster, and not lateral in rear or oblique views), which no other check sees.
Per sensor:

1. each joint relative to the pelvis (SpineBase / PELVIS), sensor frame (the pelvis itself
   relative to its median position);
2. a gait signal: the fore-aft separation of the legs, sum over knee and ankle pairs of
   ``(left - right)`` projected on the main horizontal axis of those differences (PCA);
   the stride period from its autocorrelation (0.6-2.0 s); cycles start at its maxima;
3. phase in [0, 1) linear in time between consecutive maxima (a cycle whose length is off
   the period by more than 35 % is not judged; the partial cycles at either end of the
   record take the median cycle length);
4. template per (joint, phase bin, axis) = median over the cycles of the accepted samples,
   placed at the median phase of the bin's frames; the template at a sample's exact phase is
   interpolated linearly (circularly) between those nodes, so a fast foot is not judged
   against a bin-wide smear. With ``mirror`` (default) the template of a bin is the median of
   the TRACKED accepted samples where at least ``coverage`` of the bin's frames have one;
   elsewhere (the joint is hidden at that phase in most strides: self-occlusion recurs at the
   same phase every stride, so a median of every sample learns the drift) the joint's
   left/right twin half a stride later, mirrored by the body's sagittal reflection fitted in
   the sensor frame (``mirror_template``); where neither is available, the median of every
   accepted sample (the first version's template);
5. residual = distance to the template; per joint a robust scale ``s = 1.4826 MAD`` around the
   median residual; a sample the Kinect reported INFERRED (evidence the joint was hidden) is
   rejected when its residual exceeds ``max(inferred_floor_m, median + inferred_k_mad * s)``
   (against a mirrored twin: beyond ``mirror_floor_m``) and, with ``toward_cos`` > -1, points
   towards the sensor (occlusion drift pulls a hidden joint towards the visible surface);
   a TRACKED one (only with ``tracked = true``) beyond ``max(floor_m, median + k_mad * s)``;
6. once more with the templates rebuilt from the samples not rejected (``iterations``).

The residual of every sample (also those other checks rejected) is returned as well: the
clean stage uses it to *confirm* the calls of the noisier checks (``PhaseParams.confirm_m``):
a sample that lies on its joint's usual path is not an outlier, whatever one frame's
neighbours, its cluster, or a bone length said.

Pure numpy; positions float64 (n, J, 3) metres, sensor frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.joints import JointSet
from kinlog.stages.clean.arrays import finite3, nan_median_last
from kinlog.stages.clean.params import PhaseParams
from kinlog.types import TrackingState


def _pelvis(js: JointSet) -> int:
    for name in ("SpineBase", "PELVIS"):
        if js.has(name):
            return js.index(name)
    return 0


def _idx(js: JointSet, names: tuple[str, ...]) -> list[int]:
    return [js.index(n) for n in names if js.has(n)]


def _fill(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN (edges held); all-NaN stays NaN."""
    f = np.isfinite(x)
    if f.all() or not f.any():
        return x
    i = np.arange(x.size)
    return np.interp(i, i[f], x[f])


def gait_signal(rel: np.ndarray, ok: np.ndarray, js: JointSet) -> np.ndarray:
    """float64 (n,): fore-aft leg separation (m), NaN-free where computable (else all NaN)."""
    n = rel.shape[0]
    left = _idx(js, ("KneeLeft", "AnkleLeft", "KNEE_LEFT", "ANKLE_LEFT"))
    right = _idx(js, ("KneeRight", "AnkleRight", "KNEE_RIGHT", "ANKLE_RIGHT"))
    if not left or len(left) != len(right):
        return np.full(n, np.nan)
    both = ok[:, left] & ok[:, right]
    d = np.where(both[:, :, None], rel[:, left] - rel[:, right], np.nan)[:, :, [0, 2]]  # horizontal
    flat = d.reshape(-1, 2)
    flat = flat[np.isfinite(flat).all(axis=1)]
    if flat.shape[0] < 10:
        return np.full(n, np.nan)
    # main horizontal axis of the leg differences = the walking direction in this view
    w, v = np.linalg.eigh(flat.T @ flat)
    axis = v[:, int(np.argmax(w))]
    proj = d @ axis  # (n, pairs)
    cnt = np.isfinite(proj).sum(axis=1)
    sig = np.where(cnt > 0, np.nansum(np.where(np.isfinite(proj), proj, 0.0), axis=1) / np.maximum(cnt, 1), np.nan)
    return _fill(sig)


def stride_period(sig: np.ndarray, rate_hz: float, lo_s: float = 0.6, hi_s: float = 2.0) -> float:
    """Stride period in frames from the autocorrelation of ``sig`` (NaN when not periodic)."""
    x = sig - np.mean(sig)
    n = x.size
    lo, hi = int(lo_s * rate_hz), min(int(hi_s * rate_hz), n // 2)
    if not np.isfinite(x).all() or hi <= lo + 2:
        return float("nan")
    m = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(x, m)
    ac = np.fft.irfft(f * np.conj(f), m)[: hi + 2]
    if not ac[0] > 0:
        return float("nan")
    ac = ac / ac[0]
    k = lo + int(np.argmax(ac[lo:hi + 1]))
    if ac[k] < 0.3:  # not a gait
        return float("nan")
    if lo < k < hi + 1:  # parabolic refinement
        a, b, c = ac[k - 1], ac[k], ac[k + 1]
        den = a - 2 * b + c
        return float(k + (0.5 * (a - c) / den if den < 0 else 0.0))
    return float(k)


def gait_phase(sig: np.ndarray, t_s: np.ndarray, period: float, tol: float = 0.35) -> np.ndarray:
    """float64 (n,): phase in [0, 1) between consecutive maxima of ``sig`` (before the first and
    after the last one, counted with the median cycle length); NaN in a cycle whose length is
    off ``period`` (frames) by more than ``tol``."""
    n = sig.size
    ph = np.full(n, np.nan)
    if not np.isfinite(period) or n < 3:
        return ph
    half = max(int(0.35 * period), 1)
    pad = np.pad(sig, half, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1)
    peaks = np.flatnonzero((sig >= win.max(axis=1)) & (sig > np.median(sig)))
    # a maximum within half a window of either end may just be where the record stops
    peaks = peaks[(peaks >= half) & (peaks < n - half)]
    if peaks.size < 2:
        return ph
    # keep the first of equal neighbouring maxima
    peaks = peaks[np.concatenate([[True], np.diff(peaks) > half])]
    lengths = []
    for a, b in zip(peaks[:-1], peaks[1:], strict=True):
        if abs((b - a) - period) > tol * period:
            continue
        ta, tb = t_s[a], t_s[b]
        ph[a:b] = (t_s[a:b] - ta) / (tb - ta)
        lengths.append(tb - ta)
    if lengths:
        # the partial cycles before the first and after the last maximum, with the median stride
        T = float(np.median(lengths))
        a, b = int(peaks[0]), int(peaks[-1])
        head = 1.0 - (t_s[a] - t_s[:a]) / T
        ph[:a] = np.where(head > 0, head, np.nan)
        tail = (t_s[b:] - t_s[b]) / T
        ph[b:] = np.where(tail < 1, tail, np.nan)
    return ph


def _fill_holes(out: np.ndarray) -> np.ndarray:
    """A joint with no accepted sample in a node takes the mean of its nearest filled
    neighbours, circularly, up to 3 nodes away (values (K, J, 3))."""
    for _ in range(3):
        hole = np.isnan(out)
        if not hole.any():
            break
        prev, nxt = np.roll(out, 1, axis=0), np.roll(out, -1, axis=0)
        fill = np.where(np.isnan(prev), nxt, np.where(np.isnan(nxt), prev, 0.5 * (prev + nxt)))
        out = np.where(hole, fill, out)
    return out


@dataclass(frozen=True, eq=False)
class PhaseBins:
    """Templates of several sample masks over the same phase bins (``phase_templates_multi``).

    Attributes:
        node: float64 (K,) node phases, ascending in [0, 1) (the non-empty bins).
        values: list of float64 (K, J, 3), one per mask (holes filled up to 3 nodes away).
        node_bin: int64 (K,) the bin of each node; node_of_bin: int64 (bins,), -1 for empty bins.
        frames: float64 (K,) frames per node; counts: list of float64 (K, J) accepted samples
            per node and joint, one per mask.
    """

    node: np.ndarray
    values: list[np.ndarray]
    node_bin: np.ndarray
    node_of_bin: np.ndarray
    frames: np.ndarray
    counts: list[np.ndarray]


def phase_templates_multi(rel: np.ndarray, oks: list[np.ndarray], phase: np.ndarray, bins: int) -> PhaseBins:
    """``phase_templates`` for several masks of the same samples at once (one sort)."""
    j = rel.shape[1]
    m = len(oks)
    have = np.isfinite(phase)
    b = np.where(have, np.minimum((np.nan_to_num(phase) * bins).astype(np.int64), bins - 1), -1)
    order = np.argsort(b, kind="stable")
    order = order[b[order] >= 0]
    bs = b[order]
    counts = np.bincount(bs, minlength=bins)
    width = int(counts.max()) if counts.size else 0
    if width == 0:
        return PhaseBins(np.zeros(0), [np.full((0, j, 3), np.nan)] * m, np.zeros(0, np.int64),
                         np.full(bins, -1, np.int64), np.zeros(0), [np.zeros((0, j))] * m)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(bs.size) - start[bs]
    pg = np.full((bins, width), np.nan)
    pg[bs, slot] = phase[order]
    node = nan_median_last(pg)
    ro = rel[order]
    # (bin, joint, axis, slot): the samples of a bin contiguous on the last axis, so the sort
    # that takes the median needs no transposed copy
    grid = np.full((bins, m * j, 3, width), np.nan)
    cnt = []
    for i, ok in enumerate(oks):
        oo = ok[order]
        grid[bs, i * j:(i + 1) * j, :, slot] = np.where(oo[:, :, None], ro, np.nan)
        cnt.append(np.bincount((bs[:, None] * j + np.arange(j)).ravel(), weights=oo.ravel(),
                               minlength=bins * j).reshape(bins, j))
    out = nan_median_last(grid)
    keep = counts > 0
    node_bin = np.flatnonzero(keep)
    node_of_bin = np.where(keep, np.cumsum(keep) - 1, -1)
    vals = [_fill_holes(out[keep, i * j:(i + 1) * j]) for i in range(m)]
    return PhaseBins(node[keep], vals, node_bin, node_of_bin, counts[keep].astype(np.float64),
                     [c[keep] for c in cnt])


def phase_templates(rel: np.ndarray, ok: np.ndarray, phase: np.ndarray, bins: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Robust path of each joint over the gait cycle.

    The frames with a phase are grouped into ``bins`` equal phase bins; each non-empty bin is
    a node at the median phase of its frames (not the bin centre: with 30 Hz and a ~1.1 s
    stride each bin holds samples at the same few phases, and a fast foot moves centimetres
    within half a bin), valued at the median of the accepted samples per (joint, axis).

    Returns:
        (node phases float64 (K,) ascending in [0, 1), values float64 (K, J, 3), NaN where
        no accepted sample of that joint fell in the bin and no neighbour within 3 nodes had one).
    """
    pb = phase_templates_multi(rel, [ok], phase, bins)
    return pb.node, pb.values[0]


def template_at(node: np.ndarray, tmpl: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Template (nodes at phases ``node`` (K,), values (K, J, 3)) at each frame's phase, linear
    between neighbouring nodes (circular): float64 (n, J, 3), NaN where the phase is NaN."""
    k = node.size
    n = phase.size
    out = np.full((n, tmpl.shape[1], 3), np.nan)
    if k == 0:
        return out
    have = np.isfinite(phase)
    ph = np.where(have, phase, 0.0)
    i0 = np.searchsorted(node, ph, side="right") - 1  # -1: before the first node
    i1 = i0 + 1
    p0 = np.where(i0 < 0, node[-1] - 1.0, node[i0 % k])
    p1 = np.where(i1 >= k, node[0] + 1.0, node[i1 % k])
    w = np.clip((ph - p0) / np.maximum(p1 - p0, 1e-9), 0.0, 1.0)[:, None, None]
    a = tmpl[i0 % k]
    out = tmpl[i1 % k]
    out -= a
    out *= w
    out += a
    out[~have] = np.nan
    return out


def fit_reflection(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Least-squares improper rigid map ``b ~ M a + t`` with ``det M = -1`` (a mirror, Kabsch
    with the determinant forced): the body's sagittal-plane reflection in the sensor frame.

    Args:
        a, b: float64 (m, 3) paired points.

    Returns:
        (M float64 (3, 3), t float64 (3,)), or None with fewer than 10 pairs or a degenerate
        (collinear) configuration.
    """
    if a.shape[0] < 10:
        return None
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    h = (a - ca).T @ (b - cb)
    try:
        u, sv, vt = np.linalg.svd(h)
    except np.linalg.LinAlgError:
        return None
    if not sv[1] > 1e-9 * max(sv[0], 1e-12):
        return None
    # the best rotation is V U^T; the best improper map flips the axis of the smallest
    # singular value so that the determinant is -1
    d = np.ones(3)
    d[2] = -1.0 if np.linalg.det(vt.T @ u.T) > 0 else 1.0
    m = vt.T @ np.diag(d) @ u.T
    return m, cb - m @ ca


def fit_reflection_trimmed(a: np.ndarray, b: np.ndarray, rounds: int = 2) -> tuple[np.ndarray, np.ndarray] | None:
    """``fit_reflection`` refitted ``rounds`` times without the pairs farther than
    max(2.5 x the median distance, 2 cm): a twin pair on a mislabelled or still drifted
    template would otherwise tilt and shift the plane by centimetres."""
    refl = fit_reflection(a, b)
    for _ in range(rounds):
        if refl is None:
            return None
        e = np.sqrt(((a @ refl[0].T + refl[1] - b) ** 2).sum(axis=1))
        keep = e <= max(2.5 * float(np.median(e)), 0.02)
        refl = fit_reflection(a[keep], b[keep])
    return refl


def mirror_template(pb: PhaseBins, i_tracked: int, i_all: int, bins: int, js: JointSet, params: PhaseParams
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's expected place from TRACKED samples, its hidden phases from its mirrored twin.

    Self-occlusion recurs at the same gait phases stride after stride (the far arm passes
    behind the trunk at the same point of every swing), so a template built from every sample
    learns the drift it should detect. Built from TRACKED samples only, a joint's template has
    holes exactly where it is hidden. A walker is left/right symmetric half a stride apart:
    the right wrist at phase p is the mirror image of the left wrist at phase p + 0.5, which
    the sensor usually sees when the left one is hidden (the near side). The mirror (the
    body's sagittal plane in the sensor frame, any orientation) is fitted, not assumed: the
    improper rigid map (``fit_reflection_trimmed``) from the twins' shifted templates onto the
    joints' own templates over every (node, sided joint) where both are covered.

    Args:
        pb: templates over the phase bins, ``pb.values[i_tracked]`` of the TRACKED accepted
            samples, ``pb.values[i_all]`` of all accepted samples (the fallback).

    Returns:
        (template per node float64 (K, J, 3), source per node int8 (K, J): 0 the joint's own
        TRACKED template (at least ``coverage`` of the node's frames have a TRACKED sample), 1
        its mirrored twin, -1 the template of all samples (neither is available)).
    """
    k, j = pb.counts[i_tracked].shape
    own = pb.values[i_tracked]
    out = pb.values[i_all].copy()
    src = np.full((k, j), -1, dtype=np.int8)
    if k == 0:
        return out, src
    cov = pb.counts[i_tracked] / np.maximum(pb.frames, 1.0)[:, None]
    good = (cov >= params.coverage) & np.isfinite(own).all(axis=2)
    out[good] = own[good]
    src[good] = 0
    mir = np.asarray(js.mirror)
    sided = mir != np.arange(j)
    if not params.mirror or not sided.any():
        return out, src
    ph2 = (pb.node + 0.5) % 1.0
    twin = template_at(pb.node, own, ph2)[:, mir]
    b2 = np.minimum((ph2 * bins).astype(np.int64), bins - 1)
    n2 = pb.node_of_bin[b2]
    cov_all = np.vstack([cov, np.zeros((1, j))])  # row -1: an empty bin, not covered
    cov2 = cov_all[n2][:, mir]
    good2 = (cov2 >= params.coverage) & np.isfinite(twin).all(axis=2) & sided[None]
    pair = good & good2
    refl = fit_reflection_trimmed(twin[pair], own[pair])
    if refl is None:
        return out, src
    m, tr = refl
    mirrored = twin @ m.T + tr
    # how well the mirrored twin predicts the joint where both are known (the joint visible
    # at p, its twin at p + 0.5): per joint, the median distance between the two templates
    gap = np.where(pair, np.sqrt(((mirrored - own) ** 2).sum(axis=2)), np.nan)
    n_pair = (pair * pb.frames[:, None]).sum(axis=0)  # frames, not nodes
    q = np.full(j, np.inf)
    for jj in np.flatnonzero((n_pair >= params.mirror_min_pairs) & (n_pair > 0)):
        q[jj] = np.median(gap[pair[:, jj], jj])
    checked = q <= params.mirror_max_gap_m
    # a joint hidden wherever its twin is seen cannot be checked: its mirror is used only
    # where the twin is seen in nearly every stride
    unchecked = ~np.isfinite(q)
    use_m = ~good & good2 & (checked[None] | (unchecked[None] & (cov2 >= params.mirror_solo_coverage)))
    out[use_m] = mirrored[use_m]
    src[use_m] = 1
    return out, src


@dataclass(frozen=True, eq=False)
class _Gait:
    """One sensor's series as the phase detector sees it (n frames, J joints).

    Attributes:
        rel: float64 (n, J, 3) m, each joint relative to the pelvis (the pelvis relative to its
            median position), sensor frame.
        finite: bool (n, J), ``rel`` is finite.
        base: bool (n, J), samples still accepted whose frame has an accepted pelvis.
        phase: float64 (n,), gait phase in cycles [0, 1) (NaN: outside a complete cycle).
        fbin: int64 (n,), the phase bin of each frame (0 where the phase is NaN).
        inferred: bool (n, J), samples the Kinect reported INFERRED.
    """

    rel: np.ndarray
    finite: np.ndarray
    base: np.ndarray
    phase: np.ndarray
    fbin: np.ndarray
    inferred: np.ndarray


def _gait(pos: np.ndarray, ok: np.ndarray, state: np.ndarray, t_ns: np.ndarray, js: JointSet,
          params: PhaseParams) -> _Gait | None:
    """Steps 1-3 of the module docstring for ``pos`` float64 (n, J, 3) m (sensor frame), ``ok``
    bool (n, J), ``state`` uint8 (n, J), ``t_ns`` int64 (n,) host times; None when nothing can
    be judged (no stride period, or fewer than ``min_cycles`` complete cycles)."""
    pel = _pelvis(js)
    rel = pos - pos[:, pel][:, None]
    finite = finite3(rel)
    base = ok & ok[:, [pel]] & finite
    # the pelvis itself (the origin of the others) against its own loop in the sensor frame,
    # about its median position (a treadmill walker stays in place)
    pf = np.isfinite(pos[:, pel]).all(axis=1)
    if pf.any():
        rel[:, pel] = pos[:, pel] - np.median(pos[pf, pel], axis=0)
    finite[:, pel] = pf
    base[:, pel] = ok[:, pel] & pf
    t_s = (t_ns.astype(np.int64) - int(t_ns[0])).astype(np.float64) * 1e-9
    dt = float(np.median(np.diff(t_s)))
    if not dt > 0:
        return None
    sig = gait_signal(rel, base, js)
    period = stride_period(sig, 1.0 / dt)
    if not np.isfinite(period):
        return None
    phase = gait_phase(sig, t_s, period)
    if np.isfinite(phase).sum() < params.min_cycles * period:
        return None
    have = np.isfinite(phase)
    fbin = np.minimum((np.where(have, phase, 0.0) * params.bins).astype(np.int64), params.bins - 1)
    return _Gait(rel, finite, base, phase, fbin, state == TrackingState.INFERRED)


def _expected(g: _Gait, use: np.ndarray, src: np.ndarray, js: JointSet, params: PhaseParams
              ) -> tuple[np.ndarray, np.ndarray]:
    """(template at each sample's phase float64 (n, J, 3) m relative to the pelvis, where each
    sample's template came from int8 (n, J): 0 own TRACKED, 1 mirrored twin, -1 all samples)
    from the samples ``use`` bool (n, J); ``src`` is kept where the mirror is off or no node exists."""
    if params.mirror:
        pb = phase_templates_multi(g.rel, [use, use & ~g.inferred], g.phase, params.bins)
        tm, src_node = mirror_template(pb, 1, 0, params.bins, js, params)
        expect = template_at(pb.node, tm, g.phase)
        if pb.node.size:
            have = np.isfinite(g.phase)
            src = np.where(have[:, None], src_node[np.maximum(pb.node_of_bin[g.fbin], 0)], -1).astype(np.int8)
    else:
        node, tmpl = phase_templates(g.rel, use, g.phase, params.bins)
        expect = template_at(node, tmpl, g.phase)
    return expect, src


def _off_template(g: _Gait, d: np.ndarray, r: np.ndarray, use: np.ndarray, judge: np.ndarray, src: np.ndarray,
                  uh: np.ndarray | None, params: PhaseParams) -> np.ndarray:
    """bool (n, J): judged samples whose residual ``r`` float64 (n, J) m (``d`` (n, J, 3) m the
    residual vector) exceeds their joint's robust line from the samples ``use`` (step 5);
    ``uh`` float64 (n, J, 2): horizontal unit direction to the sensor (None: not looked at)."""
    inferred = g.inferred
    # the robust scale from every 2nd frame: as good a median, half the sorting
    rr = np.where(use & np.isfinite(r), r, np.nan)[::2].T.copy()
    cnt = np.isfinite(rr).sum(axis=1)
    med = nan_median_last(rr)
    scale = 1.4826 * nan_median_last(np.abs(rr - med[:, None]))
    with np.errstate(invalid="ignore"):
        thr = np.maximum(params.floor_m, med + params.k_mad * scale)
        thr_inf = np.maximum(params.inferred_floor_m, med + params.inferred_k_mad * scale)
        lim = np.where(inferred, thr_inf[None], thr[None])
        if params.mirror:
            # against a mirrored twin: an absolute line for INFERRED samples (the residual
            # spread of this joint's own samples says nothing of how well the twin fits)
            lim = np.where(src == 1, np.where(inferred, params.mirror_floor_m, np.inf), lim)
        bad = judge & (r > lim) & (cnt[None] >= 5)
        if uh is not None:
            toward = (d[..., [0, 2]] * uh).sum(axis=2) / np.maximum(r, 1e-12)
            bad &= ~inferred | (toward >= params.toward_cos)
    return bad


def phase_rejects(pos: np.ndarray, ok: np.ndarray, state: np.ndarray, t_ns: np.ndarray, js: JointSet,
                  params: PhaseParams, info: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Samples off their joint's gait-phase template (see the module docstring).

    Args:
        pos: float64 (n, J, 3) sensor frame, metres; ok: bool (n, J) samples still accepted
            (only they build the templates and only they can be rejected);
        state: uint8 (n, J) tracking states; t_ns: int64 (n,) host times.
        info: optional dict, filled with ``mirror_calls`` (rejections judged against a
            mirrored twin) and ``mirror_samples`` (samples whose template came from one).

    Returns:
        (bool (n, J) samples to reject, float64 (n, J) residual in metres of EVERY finite
        sample whose frame has a finite pelvis (also samples already rejected: the
        confirmation step uses it; the pelvis against its own loop about its median
        position), NaN where not judged: frames outside a complete cycle). Nothing is judged
        when no stride period is found (not walking) or fewer than ``min_cycles`` cycles are
        complete.
    """
    n, j, _ = pos.shape
    bad = np.zeros((n, j), dtype=bool)
    resid = np.full((n, j), np.nan)
    if n < 10:
        return bad, resid
    g = _gait(pos, ok, state, t_ns, js, params)
    if g is None:
        return bad, resid
    judge = g.base if params.tracked else g.base & g.inferred
    use = g.base.copy()
    src = np.full((n, j), -1, dtype=np.int8)
    uh = None
    if params.toward_cos > -1:
        # occlusion drift pulls a hidden joint towards the sensor (the visible surface): the
        # horizontal direction from each sample to the sensor (the origin of its frame)
        uh = -pos[..., [0, 2]]
        uh /= np.maximum(np.sqrt((uh ** 2).sum(axis=2)), 1e-9)[..., None]
    for _ in range(params.iterations):
        expect, src = _expected(g, use, src, js, params)
        d = g.rel - expect
        r = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2)  # faster than linalg.norm here
        r[~g.finite] = np.nan
        bad = _off_template(g, d, r, use, judge, src, uh, params)
        use = g.base & ~bad
        resid = r
    if info is not None:
        info["mirror_samples"] = int(((src == 1) & g.base).sum())
        info["mirror_calls"] = int((bad & ok & (src == 1)).sum())
    return bad & ok, resid
