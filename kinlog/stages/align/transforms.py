"""Every sensor's rigid transform to the reference, from the joints both see (step 5 of
:func:`kinlog.stages.align.align_session`).

The sensors' Skeletons are on the reference timeline (resampled) and in their own frames;
the fit itself is :func:`kinlog.stages.align.rigid.fit_rigid` on joint pairs (metres).
"""

from __future__ import annotations

import logging

import numpy as np

from kinlog.errors import StageError
from kinlog.stages.align.params import RigidParams
from kinlog.stages.align.rigid import RigidFit, fit_rigid
from kinlog.types import RigidTransform, Skeletons, TrackingState

log = logging.getLogger(__name__)

SUSPECT_SIGMA_RATIO = 1.5  # residual scale vs the median of the other fits
SUSPECT_SIGMA_EXCESS_M = 0.01  # ... and above it by this much (noise-free data: ratios of mm)


def usable(sk: Skeletons, rp: RigidParams) -> np.ndarray:
    """Joint-frames a rigid fit may use, bool (n_frames, n_joints): valid and finite, and
    TRACKED when ``rp.tracked_only``."""
    ok = sk.valid & np.isfinite(sk.positions).all(2)
    return ok & (sk.state == TrackingState.TRACKED) if rp.tracked_only else ok


def joint_pairs(a: Skeletons, b_pos: np.ndarray, b_valid: np.ndarray, rp: RigidParams,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The joint pairs a fit of ``a`` onto ``b`` uses.

    a: Skeletons on the same timeline as b (own frame); b_pos float64 (n_frames, n_joints, 3)
    in the target frame, m; b_valid bool (n_frames, n_joints). Past ``rp.max_pairs`` pairs
    only every k-th frame is kept. Returns (a's points (n, 3), b's points (n, 3), joint index
    int (n,), frames with at least one pair).
    """
    ok = usable(a, rp) & b_valid & np.isfinite(b_pos).all(2)
    n_ok = int(ok.sum())
    if n_ok > rp.max_pairs:
        # long sessions: every k-th frame (the transform is constant; far fewer pairs pin it)
        k = -(-n_ok // rp.max_pairs)
        ok = ok & (np.arange(ok.shape[0]) % k == 0)[:, None]
    frames = int(ok.any(axis=1).sum())
    # the pairs in row-major order, as boolean indexing gives them (np.take is several times faster)
    idx = np.flatnonzero(ok)
    j = idx % a.n_joints
    return (np.take(a.positions.reshape(-1, 3), idx, axis=0), np.take(b_pos.reshape(-1, 3), idx, axis=0), j,
            frames)


def fit_onto(src: Skeletons, dst_pos: np.ndarray, dst_valid: np.ndarray, rp: RigidParams, name: str) -> RigidFit:
    """The rigid fit src's frame -> dst's frame (arguments as :func:`joint_pairs`); raises
    StageError naming ``name`` when the pairs cannot pin it."""
    p, q, j, frames = joint_pairs(src, dst_pos, dst_valid, rp)
    return fit_rigid(p, q, rp, name=name, n_frames=frames, joint=j)


def transformed(sk: Skeletons, tf: RigidTransform, frame: str) -> Skeletons:
    """``sk`` with its positions mapped by ``tf`` into ``frame`` (same timeline)."""
    return sk.with_(positions=tf.apply(sk.positions), frame=frame)


def median_residual(src: Skeletons, dst: Skeletons, rp: RigidParams, name: str,
                    given: RigidTransform | None) -> float:
    """Median distance (m) between src's joints mapped onto dst and dst's, under a fit, or
    under ``given`` when there is one; src and dst on one timeline. Raises StageError."""
    if given is None:
        return float(np.median(fit_onto(src, dst.positions, usable(dst, rp), rp, name).residuals))
    p, q, _j, _f = joint_pairs(src, dst.positions, usable(dst, rp), rp)
    if len(p) < rp.min_pairs:
        raise StageError(f"{name}: only {len(p)} joint pairs")
    return float(np.median(np.linalg.norm(given.apply(p) - q, axis=1)))


def fit_all(rs: dict[str, Skeletons], ref: str, sensors: list[str], rp: RigidParams,
            given: dict[str, RigidTransform], given_method: dict[str, str],
            keep: dict[str, tuple[RigidTransform, RigidFit, str]] | None = None,
            ) -> tuple[dict[str, RigidTransform], dict[str, RigidFit], dict[str, str]]:
    """Every sensor's transform to the reference.

    rs: sensor -> Skeletons on the reference timeline, own frame; sensors: the reference
    first. given: sensor -> transform (own frame -> reference) from a calibration, with its
    method name in ``given_method``. keep: sensor -> (transform, fit, method) of a previous
    round whose inputs are unchanged (taken as they are). A sensor with too little overlap
    with the reference is fitted to an already aligned one (``rp.chain``, a spanning tree).
    Returns (sensor -> transform, sensor -> RigidFit of the fitted ones, sensor -> method);
    raises StageError naming the first sensor that cannot be fitted at all.
    """
    transforms: dict[str, RigidTransform] = {ref: RigidTransform.identity()}
    methods: dict[str, str] = {ref: "identity"}
    fits: dict[str, RigidFit] = {}
    errors: dict[str, StageError] = {}
    method = "tls-irls" if rp.robust != "none" else "tls"
    for s in sensors[1:]:
        if s in given:
            transforms[s] = given[s]
            methods[s] = given_method[s]
            continue
        if keep and s in keep:
            transforms[s], fits[s], methods[s] = keep[s]
            continue
        try:
            fits[s] = fit_onto(rs[s], rs[ref].positions, usable(rs[ref], rp), rp, s)
            transforms[s] = fits[s].transform
            methods[s] = f"{method}-{rp.robust}" if rp.robust != "none" else method
        except StageError as err:
            errors[s] = err
    # a spanning tree: fit what lacks overlap with the reference to an aligned sensor
    while errors and rp.chain:
        progress = False
        for s in list(errors):
            for k in [k for k in sensors if k in transforms and k != ref]:
                tk = transformed(rs[k], transforms[k], ref)
                try:
                    fits[s] = fit_onto(rs[s], tk.positions, usable(tk, rp), rp, f"{s} via {k}")
                except StageError:
                    continue
                transforms[s] = fits[s].transform
                methods[s] = f"{method}-{rp.robust}-via:{k}"
                del errors[s]
                progress = True
                break
        if not progress:
            break
    if errors:
        s, first = next(iter(errors.items()))
        raise StageError(f"cannot estimate the transform of {s} to the reference {ref}: {first}") from first
    return transforms, fits, methods


def suspect_fits(fits: dict[str, RigidFit]) -> set[str]:
    """Sensors whose robust residual scale is far above the others' (a wrong clock alias, a
    wrong mirror decision or another subject leave ~2x, centimetres more), each with a warning;
    needs >= 3 fits.
    On the simulator the residual scales of one session lie within ~1.25x of their median."""
    if len(fits) < 3:
        return set()
    out = set()
    for s, f in fits.items():
        others = float(np.median([g.sigma_m for k, g in fits.items() if k != s]))
        if f.sigma_m > SUSPECT_SIGMA_RATIO * others and f.sigma_m - others > SUSPECT_SIGMA_EXCESS_M:
            log.warning("%s: its fit's residual scale %.1f cm is %.1fx the other sensors' (%.1f cm): check its "
                        "clock, facing and subject (summary: suspect_fit)", s, f.sigma_m * 100, f.sigma_m / others,
                        others * 100)
            out.add(s)
    return out
