"""kinlog's post-fusion steps: a windowed constant-velocity state-space smoother of the fused
series and a projection onto constant bone lengths.

Shapes: ``pos`` float64 (f, j, 3) metres, ``valid`` bool (f, j); frame offsets are in frames.

Smoother. Per joint and axis the fused position follows a constant-velocity model driven by
white acceleration of spectral density ``q`` (m^2/s^3), observed with white noise of variance
``r`` (m^2 per axis). The estimate at frame t is the exact Kalman (RTS) smoother of that model
over the window t-H..t+H with a diffuse prior, using only the valid samples of the window:

    minimise   sum_u |s_{u+1} - F s_u|^2_{(lam Qb)^-1} + sum_{u valid} (y_u - p_u)^2
    F = [[1, 1], [0, 1]], Qb = [[1/3, 1/2], [1/2, 1]] (frame units), lam = q dt^3 / r

which is linear in the samples: ``p_t = sum_u k_u y_{t+u}`` with a kernel that depends only on
``lam`` and on which samples are valid. ``lam`` is per joint and, by default, per frame: ``r``
is the joint's own running mean fused variance (:func:`adaptive_lam`), rounded to a quarter
octave so that a session needs few kernels. A full window is a convolution (one per joint class
with fixed ``r``; one per joint and run of equal ``lam`` otherwise); a window cut by a gap or the
session edge gets the kernel of its own validity pattern (one small solve per distinct pattern).
The streaming form applies the same kernels to the last 2H+1 fused frames, so it equals the
batch form with an output delay of H frames.

Gap bound: nothing is filled. A joint-frame without a fused value stays missing; a sample more
than H frames away never influences a frame; a valid frame whose window holds fewer than two
valid samples (the model's velocity is then undetermined) keeps its fused value.

Bone lengths. Bones are rigid, so each bone's length is estimated per frame as the mean of the
smoothed series' bone lengths over a causal window of ``bone_window`` frames (>= ``min_samples``
of them), and the smoothed skeleton is projected onto those lengths: for each bone the length
error is removed along the bone, split between its two joints in proportion to their variances
(the stiffer, better-known joint moves less); ``iterations`` sweeps over the bones, grouped so
that no two bones of a group share a joint (each group is one vectorised step). The bones are
the joint set's tree plus, by default, the pelvis (hip to hip), which is rigid on a real body.
"""

from __future__ import annotations

import math
from functools import lru_cache
from itertools import pairwise
from typing import Any

import numpy as np

from kinlog.errors import StageError
from kinlog.stages.fuse.methods import where_xyz, window_sums
from kinlog.stages.fuse.params import CvSmootherParams

CLASSES = ("trunk", "arm", "hand", "knee", "foot")


def joint_class(name: str) -> int:
    """Index in :data:`CLASSES` of a joint name (Kinect v2 CamelCase or Azure UPPER_CASE)."""
    n = name.lower().replace("_", "")
    if any(k in n for k in ("hand", "thumb", "wrist")):
        return 2
    if any(k in n for k in ("ankle", "foot")):
        return 4
    if "knee" in n:
        return 3
    if "elbow" in n or (n.startswith("shoulder")):
        return 1
    return 0


def joint_classes(names: tuple[str, ...] | list[str]) -> np.ndarray:
    """intp (j,) class index of every joint."""
    return np.array([joint_class(n) for n in names], dtype=np.intp)


# -- the windowed constant-velocity smoother ---------------------------------------------------

@lru_cache(maxsize=64)
def _process_normal(n: int, lam: float) -> np.ndarray:
    """(2n, 2n) normal matrix of the process terms (state order p_0, v_0, p_1, v_1, ...)."""
    f = np.array([[1.0, 1.0], [0.0, 1.0]])
    qi = np.linalg.inv(lam * np.array([[1.0 / 3.0, 0.5], [0.5, 1.0]]))
    blk = np.hstack([-f, np.eye(2)])  # residual s_{u+1} - F s_u on (s_u, s_{u+1})
    local = blk.T @ qi @ blk  # (4, 4)
    out = np.zeros((2 * n, 2 * n))
    for u in range(n - 1):
        out[2 * u:2 * u + 4, 2 * u:2 * u + 4] += local
    out.setflags(write=False)
    return out


def cv_kernels(codes: np.ndarray, n: int, lam: float) -> np.ndarray:
    """Smoothing kernels at the window centre for validity patterns.

    Args:
        codes: int64 (m,) bit u = sample at offset ``u - n // 2`` is valid (each with >= 2 bits).
        n: window length (odd). lam: ``q dt^3 / r``.

    Returns:
        float64 (m, n): ``p_centre = sum_u kernel_u y_u``, zero at invalid offsets.
    """
    bits = ((np.asarray(codes, dtype=np.int64)[:, None] >> np.arange(n)) & 1).astype(np.float64)
    nm = np.broadcast_to(_process_normal(n, float(lam)), (bits.shape[0], 2 * n, 2 * n)).copy()
    idx = 2 * np.arange(n)
    nm[:, idx, idx] += bits
    e = np.zeros((bits.shape[0], 2 * n, 1))
    e[:, 2 * (n // 2), 0] = 1.0
    col = np.linalg.solve(nm, e)[:, :, 0]  # N symmetric: its centre row = this column
    return col[:, idx] * bits


@lru_cache(maxsize=64)
def full_kernel(n: int, lam: float) -> np.ndarray:
    """The kernel of a window with every sample valid (read-only)."""
    k = cv_kernels(np.array([(1 << n) - 1]), n, lam)[0]
    k.setflags(write=False)
    return k


@lru_cache(maxsize=8192)
def _cached_kernel(code: int, n: int, lam: float) -> np.ndarray:
    return cv_kernels(np.array([code]), n, lam)[0]


def lam_per_joint(classes: np.ndarray, q: np.ndarray, r: np.ndarray, dt: float) -> np.ndarray:
    """``q dt^3 / r`` per joint from per-class q (m^2/s^3) and r (m^2)."""
    return (np.asarray(q, float) * dt**3 / np.asarray(r, float))[classes]


def smooth_cv(pos: np.ndarray, valid: np.ndarray, lam: np.ndarray, half: int) -> np.ndarray:
    """The windowed CV smoother of the module docstring. pos (f, j, 3), valid (f, j),
    lam (j,) or (f, j) (the kernel of frame t is the one of ``lam[t]``) -> (f, j, 3); NaN stays
    NaN, nothing is filled."""
    if half <= 0:
        return pos
    from scipy.ndimage import correlate1d  # here, not at import: a no-op `kinlog run` needs no scipy

    n = 2 * half + 1
    f = pos.shape[0]
    lam2 = np.broadcast_to(np.asarray(lam, dtype=np.float64), valid.shape)
    xz = where_xyz(valid, pos, 0.0)
    lams = np.unique(lam2)
    out = pos.copy()
    # frames whose whole window is valid: a convolution (invalid count in the window == 0)
    bad = np.concatenate([np.zeros((1, valid.shape[1]), np.int64), np.cumsum(~valid, axis=0, dtype=np.int64)])
    full = np.zeros(valid.shape, bool)
    if f >= n:
        full[half:f - half] = valid[half:f - half] & (bad[n:] - bad[:f - n + 1] == 0)
        if np.ndim(lam) == 1:
            cls = np.searchsorted(lams, lam)
            conv = np.empty(pos.shape)
            for i in range(lams.size):  # one convolution per joint class (C speed)
                idx = np.nonzero(cls == i)[0]
                conv[:, idx] = correlate1d(xz[:, idx], full_kernel(n, float(lams[i])), axis=0, mode="constant")
            np.copyto(out, conv, where=full[..., None])
        else:
            # lam per frame, piecewise constant in time: one convolution per joint and run
            for jc in range(valid.shape[1]):
                col = lam2[:, jc]
                cut = np.concatenate([[0], np.nonzero(col[1:] != col[:-1])[0] + 1, [f]])
                for a, b in pairwise(cut):
                    lo, hi = max(a, half), min(b, f - half)  # full windows lie inside these
                    if hi <= lo or not full[lo:hi, jc].any():
                        continue
                    seg = correlate1d(xz[lo - half:hi + half, jc], full_kernel(n, float(col[a])), axis=0,
                                      mode="constant")[half:half + hi - lo]
                    np.copyto(out[lo:hi, jc], seg, where=full[lo:hi, jc, None])
    part = valid & ~full
    if part.any():
        tt, jj = np.nonzero(part)
        offs = np.arange(-half, half + 1)
        src = tt[:, None] + offs[None, :]
        inside = (src >= 0) & (src < f)
        bits = valid[np.clip(src, 0, f - 1), jj[:, None]] & inside  # (m, n)
        keep = bits.sum(axis=1) >= 2
        tt, jj, bits, src = tt[keep], jj[keep], bits[keep], src[keep]
        if tt.size:
            cc = (bits.astype(np.int64) << np.arange(n)).sum(axis=1)
            li = np.searchsorted(lams, lam2[tt, jj])
            key = cc * lams.size + li
            uniq, inv = np.unique(key, return_inverse=True)
            kern = np.stack([_cached_kernel(int(k // lams.size), n, float(lams[k % lams.size])) for k in uniq])
            kern = kern[inv.reshape(-1)]  # (m, n), 0 at invalid offsets
            vals = xz[np.clip(src, 0, f - 1), jj[:, None]]  # (m, n, 3)
            out[tt, jj] = np.einsum("mw,mwc->mc", kern, vals)
    return out


def smooth_cv_centre(xz_buf: np.ndarray, code: np.ndarray, centre: np.ndarray, ok: np.ndarray,
                     kernels: np.ndarray, lam: np.ndarray, half: int, code_full: int | None = None
                     ) -> np.ndarray:
    """Streaming form: the smoothed centre frame of the last 2H+1 fused frames, with the same
    kernels as :func:`smooth_cv`.

    Args:
        xz_buf: (2H+1, j, 3) the frames, oldest first, zero where invalid (frames before the
            session start are invalid). code: int64 (j,) bit i = frame i of the buffer valid.
        centre: (j, 3) the centre frame as fused; ok: (j,) its validity.
        kernels: (j, 2H+1) full-window kernels (:attr:`CvSetup.kernels`); lam: (j,).

    Returns:
        (j, 3), the input value where the frame is invalid or its window has < 2 samples.
    """
    n = 2 * half + 1
    full = ok & (code == ((1 << n) - 1 if code_full is None else code_full))
    acc = np.einsum("njc,jn->jc", xz_buf, kernels)
    if full.all():
        return acc
    out = np.where(full[:, None], acc, centre)
    for jj in np.nonzero(ok & ~full)[0]:
        c = int(code[jj])
        if c.bit_count() >= 2:
            out[jj] = np.einsum("w,wc->c", _cached_kernel(c, n, float(lam[jj])), xz_buf[:, jj])
    return out


# -- projection onto constant bone lengths --------------------------------------------------------

def bone_groups(bones: np.ndarray) -> tuple[np.ndarray, ...]:
    """Bone indices grouped so that no two bones of a group share a joint (greedy colouring)."""
    groups: list[list[int]] = []
    used: list[set[int]] = []
    for b, (pa, ch) in enumerate(np.asarray(bones)):
        for g, u in zip(groups, used, strict=True):
            if pa not in u and ch not in u:
                g.append(b)
                u.update((int(pa), int(ch)))
                break
        else:
            groups.append([b])
            used.append({int(pa), int(ch)})
    return tuple(np.array(g, dtype=np.intp) for g in groups)


def bone_lengths(pos: np.ndarray, valid: np.ndarray, bones: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame bone lengths (f, b) (0 where not both joints valid) and their valid flag."""
    ok = valid[..., bones[:, 0]] & valid[..., bones[:, 1]]
    d = pos[..., bones[:, 1], :] - pos[..., bones[:, 0], :]
    ln = np.sqrt(np.einsum("...k,...k->...", d, d))
    return np.where(ok, ln, 0.0), ok


def project_bones(pos: np.ndarray, valid: np.ndarray, var: np.ndarray, length: np.ndarray,
                  bones: np.ndarray, groups: tuple[np.ndarray, ...], iterations: int) -> np.ndarray:
    """Move joints so that each bone has its target length (module docstring).

    Args:
        pos (f, j, 3); valid (f, j); var (f, j) positive variances (weights 1/var);
        length (f, b) target lengths, NaN = no target (that bone is left alone that frame).

    Returns:
        (f, j, 3); invalid joints untouched.
    """
    if iterations <= 0 or bones.shape[0] == 0:
        return pos
    xt = np.ascontiguousarray(np.moveaxis(where_xyz(valid, pos, 0.0), 0, -1))  # (j, 3, f)
    vt = np.ascontiguousarray(valid.T)
    wt = np.ascontiguousarray(var.T)
    lt = np.ascontiguousarray(length.T)  # (b, f)
    pre = []
    for g in groups:
        pa, ch = bones[g, 0], bones[g, 1]
        tgt = lt[g]
        ok = vt[pa] & vt[ch] & np.isfinite(tgt)
        va, vc = wt[pa], wt[ch]
        tot = va + vc
        pre.append((pa, ch, np.where(ok, tgt, 0.0), ok, va / tot, vc / tot))
    for _ in range(iterations):
        for pa, ch, tgt, ok, fa, fc in pre:
            d = xt[ch] - xt[pa]  # (g, 3, f)
            ln = np.sqrt(np.einsum("gkf,gkf->gf", d, d))
            good = ok & (ln > 1e-9)
            scale = np.where(good, (ln - tgt) / np.where(good, ln, 1.0), 0.0)
            d *= scale[:, None, :]
            xt[pa] += fa[:, None, :] * d
            xt[ch] -= fc[:, None, :] * d
    out = np.moveaxis(xt, -1, 0)
    return where_xyz(valid, out, pos)


def project_bones_frame(pos: np.ndarray, valid: np.ndarray, var: np.ndarray, length: np.ndarray,
                        plan: list[tuple[int, int, int]], iterations: int) -> np.ndarray:
    """:func:`project_bones` for one frame (j, 3), in plain floats: the same steps in the same
    order (the bones of a group share no joint, so one after the other is the group's step),
    without the per-call cost of ~150 small numpy operations (streaming). A joint is unpacked
    into three floats and written back as a tuple (the cheapest way in CPython); joints of no
    active bone are never written, so invalid joints come back as they went in."""
    x = pos.tolist()
    ok = valid.tolist()
    w = var.tolist()
    tg = length.tolist()
    sqrt, isfinite = math.sqrt, math.isfinite
    active = []
    for b, pa, ch in plan:
        t = tg[b]
        if ok[pa] and ok[ch] and isfinite(t):
            tot = w[pa] + w[ch]
            active.append((pa, ch, t, w[pa] / tot, w[ch] / tot))
    for _ in range(iterations):
        for pa, ch, t, fa, fc in active:
            ax, ay, az = x[pa]
            cx, cy, cz = x[ch]
            dx, dy, dz = cx - ax, cy - ay, cz - az
            ln = sqrt(dx * dx + dy * dy + dz * dz)
            if ln > 1e-9:
                sc = (ln - t) / ln
                dx, dy, dz = sc * dx, sc * dy, sc * dz
                x[pa] = (ax + fa * dx, ay + fa * dy, az + fa * dz)
                x[ch] = (cx - fc * dx, cy - fc * dy, cz - fc * dz)
    return np.array(x, dtype=np.float64)


# -- the whole post-fusion step, batch and streaming ---------------------------------------------

def fused_variance(w: np.ndarray, var: np.ndarray, classes: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Per-axis variance (f, j) of the weighted mean: sum_i W_i^2 sigma_i^2 / 3 (sigma_i^2 3-D);
    the class's ``r`` where the variances are unknown."""
    with np.errstate(invalid="ignore"):
        fv = np.sum(np.where(w > 0, w * w * np.where(np.isfinite(var), var, np.nan), 0.0), axis=-2) / 3.0
    fallback = np.broadcast_to(np.asarray(r, float)[classes], fv.shape)
    return np.where(np.isfinite(fv) & (fv > 0), fv, fallback)


def bone_targets(csum_hi: np.ndarray, csum_lo: np.ndarray, min_samples: int) -> np.ndarray:
    """Mean bone length from window sums (fields [count, sum], ...); NaN below ``min_samples``."""
    cnt = csum_hi[..., 0, :] - csum_lo[..., 0, :]
    tot = csum_hi[..., 1, :] - csum_lo[..., 1, :]
    ok = cnt >= min_samples
    return np.where(ok, tot / np.where(ok, cnt, 1.0), np.nan)


def pelvis_pair(names: tuple[str, ...] | list[str]) -> tuple[int, int] | None:
    """Indices of the left and right hip joints (Kinect v2 ``HipLeft``, Azure ``HIP_LEFT``), or None."""
    low = [n.lower().replace("_", "") for n in names]
    if "hipleft" in low and "hipright" in low:
        return low.index("hipleft"), low.index("hipright")
    return None


def quantize_lam(lam: np.ndarray, steps_per_octave: int) -> np.ndarray:
    """``lam`` rounded to ``steps_per_octave`` steps per factor 2: ``2^(k / steps)`` with k the
    rounded integer, so every input of one step gives the same float (the batch and the
    streaming form find the same cached kernel)."""
    return np.exp2(np.round(np.log2(lam) * steps_per_octave) / steps_per_octave)


def adaptive_lam(fvar: np.ndarray, ok: np.ndarray, cs: CvSetup, *, start: int = 0, sums: dict | None = None,
                 exact: int = 0, stop: int | None = None) -> np.ndarray:
    """Batch: per frame and joint ``q dt^3 / r_j(t)`` (quantized), ``r_j(t)`` the causal mean
    of the joint's fused variance ``fvar`` (f, j) over its fused frames up to the last block end
    (every ``r_every_frames``) at or before t, with the class ``r`` as a prior worth
    ``r_prior_frames`` frames. Returns (f, j).

    A time chunk: ``start`` = the session index of frame 0; ``sums`` (in-out) holds under
    ``"prefix"`` the running sums (session frames ``keys`` (n,) at block boundaries, fused
    variance and frame-count sums (n, j) before them) the previous chunk stored; the mean
    continues from the first key at or after frame ``exact`` (the first frame whose ``fvar`` is
    right: the chunk's lead is only for windows), and this chunk stores its own up to ``stop``.
    Frames of block ends before that key get the prior (they are in the discarded lead)."""
    f, j = fvar.shape
    d = cs.p.r_every_frames
    prior = cs.lam_of(np.zeros(j), np.zeros(j))  # before the first block end
    x, p_tot, p_cnt = 0, np.zeros(j), np.zeros(j)
    if start and sums is not None and "prefix" in sums:  # from the session start: nothing to go on from
        keys, tots, cnts = sums["prefix"]
        i = min(int(np.searchsorted(keys, start + exact)), keys.size - 1)
        x, p_tot, p_cnt = int(keys[i]), tots[i], cnts[i]
    if not start <= x <= start + f:
        msg = (f"fuse: chunk at session frame {start} ({f} frames) has no running sums to go on from "
               f"(nearest at frame {x}); the chunks' overlap is too short")
        raise StageError(msg)
    xl = x - start
    # the previous sums as the first addend: np.cumsum adds frame after frame, as a whole-session
    # run and the streaming form's running sums do
    tot = np.cumsum(np.concatenate([p_tot[None], np.where(ok[xl:], fvar[xl:], 0.0)]), axis=0)
    cnt = np.cumsum(np.concatenate([p_cnt[None], ok[xl:].astype(np.float64)]), axis=0)
    kb = (start + np.arange(f) + 1) // d  # block ends up to each frame
    k0 = int(kb[0]) if f else 0
    ks = np.arange(k0, int(kb[-1]) + 1 if f else k0)
    row = ks * d - x  # row of tot/cnt holding the sums before block ks's end + 1
    have = (ks > 0) & (row >= 0)
    lam_k = np.broadcast_to(prior, (ks.size, j)).copy()
    if have.any():
        lam_k[have] = cs.lam_of(tot[row[have]], cnt[row[have]])
    if sums is not None:
        last = (start + (f if stop is None else stop)) // d
        kk = np.arange(-(-x // d), last + 1)
        sums["prefix"] = (kk * d, tot[kk * d - x], cnt[kk * d - x])
    return lam_k[kb - k0]


class CvSetup:
    """What the smoother needs for one joint set and parameter set (built once).

    Attributes: ``classes`` (j,) class index, ``r`` (5,) per-class r, ``lam`` (j,) q dt^3 / r
    of the class r, ``adaptive`` (``r_source == "estimate"``: per-frame lam from
    :func:`adaptive_lam`), ``half`` H, ``bones`` (b, 2) joint indices (empty when the
    projection is off; the pelvis pair appended when ``pelvis``), ``groups``.
    """

    def __init__(self, names: tuple[str, ...], bones: np.ndarray, p: CvSmootherParams) -> None:
        self.p = p
        self.classes = joint_classes(names)
        self.r = np.asarray(p.r(), float)
        self.r_joint = self.r[self.classes]
        self.q_dt3 = np.asarray(p.q(), float)[self.classes] / p.rate_hz**3
        self.lam = lam_per_joint(self.classes, np.asarray(p.q(), float), self.r, 1.0 / p.rate_hz)
        self.adaptive = p.r_source == "estimate"
        self.half = int(p.half_window)
        b = np.asarray(bones, dtype=np.intp).reshape(-1, 2)
        hips = pelvis_pair(names)
        if p.pelvis and hips is not None and b.shape[0]:
            b = np.concatenate([b, np.array([hips], dtype=np.intp)])
        self.bones = b if p.bones else np.zeros((0, 2), np.intp)
        self.groups = bone_groups(self.bones)
        n = 2 * self.half + 1
        lams = np.unique(self.lam)
        # the full-window kernel of every joint (j, n), for the streaming form
        self.kernels = np.stack([full_kernel(n, float(v)) for v in lams])[np.searchsorted(lams, self.lam)]
        # the projection's bones in group order, for one frame at a time
        self.plan = [(int(b), int(self.bones[b, 0]), int(self.bones[b, 1])) for g in self.groups for b in g]

    def lam_of(self, fvar_sum: np.ndarray, count: np.ndarray) -> np.ndarray:
        """Quantized ``q dt^3 / r`` from running sums of the fused variance and frame counts."""
        n0 = self.p.r_prior_frames
        r = (fvar_sum + n0 * self.r_joint) / (count + n0)
        return quantize_lam(self.q_dt3 / r, self.p.lam_steps_per_octave)


def apply_cv(fused: np.ndarray, ok: np.ndarray, fvar: np.ndarray, cs: CvSetup, **chunk: Any) -> np.ndarray:
    """Batch: smooth (f, j, 3) and project onto the causal-window mean bone lengths. ``chunk``:
    the time-chunk arguments of :func:`adaptive_lam` (none: a whole session)."""
    lam = adaptive_lam(fvar, ok, cs, **chunk) if cs.adaptive else cs.lam
    out = smooth_cv(fused, ok, lam, cs.half)
    if cs.bones.shape[0] == 0 or cs.p.bone_iterations == 0:
        return out
    ln, bok = bone_lengths(out, ok, cs.bones)
    mom = np.stack([bok.astype(np.float64), ln], axis=1)  # (f, 2, b)
    # np.cumsum accumulates sequentially, as the streaming form adds frame by frame
    csum = np.concatenate([np.zeros((1, *mom.shape[1:])), np.cumsum(mom, axis=0)])
    win = window_sums(csum, cs.p.bone_window_frames, centered=False)
    zero = np.zeros_like(win)
    target = bone_targets(win, zero, cs.p.bone_min_samples)
    return project_bones(out, ok, fvar, target, cs.bones, cs.groups, cs.p.bone_iterations)
