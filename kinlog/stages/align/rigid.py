"""Errors-in-both-sets rigid fit: weighted Procrustes (Umeyama, no scale) with IRLS.

For points measured with isotropic, independent errors in BOTH sets, the total-least-squares
rigid transform (the paper's ref. [19], Fang et al. 2014, reduced to a rigid motion with equal
isotropic weights) is the weighted Procrustes solution: the SVD of the weighted cross
covariance. Unequal per-pair precision enters as weights; robustness against what the
cleaner left behind (snapped or swapped joints, per-view biases) comes from iteratively
reweighting with a Huber or Tukey function of the residual norms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinlog.errors import StageError
from kinlog.stages.align.params import RigidParams
from kinlog.stages.robust import CHI3_MEDIAN
from kinlog.types import RigidTransform


@dataclass(frozen=True, eq=False)
class RigidFit:
    """Result of :func:`fit_rigid`.

    Attributes:
        transform: src frame -> dst frame (``dst ~= R @ src + t``).
        residuals: float64 (n,), |R src_i + t - dst_i|, metres, for every pair.
        weights: float64 (n,), final IRLS weights in [0, 1].
        sigma_m: robust per-coordinate residual scale (median norm / 1.538), metres.
        rotation_std_deg: the noise-only standard error of the rotation about its worst axis
            (sigma over the points' spread; the degeneracy gate ``max_rotation_std_deg``).
        posterior_rotation_std_deg: the MAP fit's rotation standard error about its worst
            axis with the noise's time correlation and the per-joint view-bias prior: the
            honest uncertainty of a skeleton-based calibration.
        position_std_m: standard error of the sensor's position (lever arm x rotation error,
            plus the joints' mean bias), metres.
        spread_m: float64 (3,), RMS extent of the weighted src points along their principal axes.
        motion_m: float64 (3,), the same for the joints' motion about their own means.
        iterations: IRLS iterations used.
        n_pairs: pairs given; n_inliers: pairs with weight > 0.5.
        rotation_cov: float64 (3, 3), the posterior covariance of the small rotation vector
            (rad^2, dst frame) behind ``posterior_rotation_std_deg`` (None when singular).
        centre_m: float64 (3,), the weighted centroid of the src points (src frame, m): the
            subject, where the fit's position is pinned independently of its rotation.
        centre_std_m: standard error of the transformed centre ``R centre + t`` (m, all three
            coordinates together): ``position_std_m`` without the lever-arm term.
    """

    transform: RigidTransform
    residuals: np.ndarray
    weights: np.ndarray
    sigma_m: float
    rotation_std_deg: float
    spread_m: np.ndarray
    motion_m: np.ndarray
    iterations: int
    n_pairs: int
    n_inliers: int
    posterior_rotation_std_deg: float = float("nan")
    position_std_m: float = float("nan")
    rotation_cov: np.ndarray | None = None
    centre_m: np.ndarray | None = None
    centre_std_m: float = float("nan")


def weighted_procrustes(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None) -> RigidTransform:
    """Proper rotation R and translation t minimising sum w_i |R src_i + t - dst_i|^2.

    src, dst: float64 (n, 3) finite; w: float64 (n,) >= 0 (ones if None). Raises StageError
    when the weights sum to zero.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = np.ones(len(src)) if w is None else np.asarray(w, dtype=np.float64)
    ws = float(w.sum())
    if not ws > 0:
        raise StageError("rigid fit: all pair weights are zero")
    cs = w @ src / ws
    cd = w @ dst / ws
    h = (src * w[:, None]).T @ dst - ws * np.outer(cs, cd)
    rot = _rotation_from(h)
    return RigidTransform(rot, cd - rot @ cs)


def _joint_centred(x: np.ndarray, joint: np.ndarray, w: np.ndarray, n_groups: int) -> np.ndarray:
    """x minus the weighted mean of its joint group (n, 3)."""
    ws = np.bincount(joint, weights=w, minlength=n_groups)
    means: np.ndarray = np.stack([np.bincount(joint, weights=w * x[:, k], minlength=n_groups) for k in range(3)],
                                 axis=1)
    means = means / np.where(ws > 0, ws, 1.0)[:, None]
    return x - means[joint]


def _rotation_from(h: np.ndarray) -> np.ndarray:
    """Proper rotation maximising trace(R H) for a weighted cross-covariance h (3, 3)."""
    u, _s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def _procrustes_offsets(src: np.ndarray, dst: np.ndarray, w: np.ndarray, joint: np.ndarray | None,
                        n_groups: int, shrink: float) -> tuple[RigidTransform, np.ndarray]:
    """Rigid fit with (optionally) a constant offset per joint: (transform, per-pair offset).

    Minimises sum_i w_i |R src_i + t + d_j(i) - dst_i|^2 + shrink * sum_j |d_j|^2, the MAP
    estimate of a per-joint offset under a Gaussian prior (``shrink`` = noise variance / prior
    variance, per effective sample), in closed form. For fixed (R, t) the best offset is
    d_j = -sum_j w r / (W_j + shrink) (r the residual without offset); putting it back splits
    the cost into the scatter of each joint about its own weighted mean, which only the
    rotation sees (the joint's motion), plus the joint means' misfit with the weight
    lambda_j = W_j shrink / (W_j + shrink). Both are weighted squared distances under the same
    rigid motion, so one weighted Procrustes (one SVD) of the two cross-covariances together
    is the exact minimiser: ``shrink = 0`` gives free offsets (rotation from the motion
    alone), a large ``shrink`` plain Procrustes. (An alternation between offsets and
    Procrustes converges very slowly here, because the motion pins the rotation weakly: it
    stopped ~0.3 deg off on bias-only data where this is exact.)
    """
    if joint is None:
        return weighted_procrustes(src, dst, w), np.zeros_like(src)
    ws_j = np.bincount(joint, weights=w, minlength=n_groups)
    ws = float(ws_j.sum())
    if not ws > 0:
        raise StageError("rigid fit: all pair weights are zero")
    w_src = src * w[:, None]  # its columns are w * src[:, k] (the products are the same)
    s_j = np.stack([np.bincount(joint, weights=w_src[:, k], minlength=n_groups) for k in range(3)], axis=1)
    d_j = np.stack([np.bincount(joint, weights=w * dst[:, k], minlength=n_groups) for k in range(3)], axis=1)
    pos = ws_j > 0
    wj = np.where(pos, ws_j, 1.0)
    ps = s_j / wj[:, None]  # joint means, src
    qd = d_j / wj[:, None]  # joint means, dst
    # within-joint cross-covariance: sum w src dst^T - sum_j W_j ps_j qd_j^T
    within = w_src.T @ dst - (ps * ws_j[:, None]).T @ qd
    lam = np.where(pos, ws_j * shrink / (ws_j + shrink), 0.0) if shrink > 0 else np.zeros(n_groups)
    # the translation's gauge: lambda-weighted centroid of the joint means (W-weighted when free)
    g = lam if lam.sum() > 0 else ws_j
    cs = g @ ps / g.sum()
    cd = g @ qd / g.sum()
    between = ((ps - cs) * lam[:, None]).T @ (qd - cd)
    rot = _rotation_from(within + between)
    tf = RigidTransform(rot, cd - rot @ cs)
    d = (qd - ps @ rot.T - tf.translation) * (ws_j / (ws_j + shrink))[:, None] if shrink > 0 else \
        qd - ps @ rot.T - tf.translation
    d[~pos] = 0.0
    return tf, np.take(d, joint, axis=0)  # (take: the same rows as d[joint], a third of the time)


def _residual_norms(src: np.ndarray, dst: np.ndarray, tf: RigidTransform, off: np.ndarray) -> np.ndarray:
    """|R src + t + off - dst| per pair (n,), with one temporary instead of four."""
    e = src @ tf.rotation.T
    e += tf.translation
    e += off
    e -= dst
    return np.sqrt(np.einsum("ij,ij->i", e, e))


def _weights(r: np.ndarray, sigma: float, kind: str, k: float) -> np.ndarray:
    if kind == "none" or sigma <= 0:
        return np.ones_like(r)
    c = k * sigma
    if kind == "huber":
        return np.minimum(1.0, c / np.maximum(r, 1e-300))
    u = r / c
    return np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)


def _spread(src: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ws = w.sum()
    c = w @ src / ws
    cov = ((src - c) * w[:, None]).T @ (src - c) / ws
    ev, vec = np.linalg.eigh(cov)
    return np.sqrt(np.clip(ev[::-1], 0.0, None)), vec[:, ::-1]


def fit_rigid(src: np.ndarray, dst: np.ndarray, params: RigidParams, *, name: str = "sensor",
              n_frames: int | None = None, joint: np.ndarray | None = None) -> RigidFit:
    """Robust rigid transform src -> dst from paired points (IRLS weighted Procrustes).

    src, dst: float64 (n, 3), the same joints at the same times in two frames, metres;
    only finite rows are used by the caller's choice (pass finite rows only).
    n_frames: how many distinct frames the pairs come from (checked against min_frames).
    joint: int (n,), the joint index of each pair; with ``params.joint_offsets`` each joint
        gets a free constant offset (a per-view bias) and the rotation comes from the motion.
    Raises StageError naming ``name`` when there are too few pairs or frames, or when the
    point set is degenerate (too little spread, rotation not determined to
    ``max_rotation_std_deg``).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n = len(src)
    if n < params.min_pairs:
        msg = f"{name}: only {n} joint pairs valid in both views at the same time, need >= {params.min_pairs}"
        raise StageError(msg)
    if n_frames is not None and n_frames < params.min_frames:
        msg = f"{name}: joint pairs come from only {n_frames} common frames, need >= {params.min_frames}"
        raise StageError(msg)
    grp = None
    n_groups = 0
    if params.joint_offsets and joint is not None:
        uniq, grp = np.unique(np.asarray(joint), return_inverse=True)
        n_groups = uniq.size
    # Huber first (a convex start), then the chosen function from there.
    w = np.ones(n)
    shrink = 0.0
    tf, off = _procrustes_offsets(src, dst, w, None, 0, 0.0)
    it = 0
    for it in range(1, params.max_iter + 1):
        r = _residual_norms(src, dst, tf, off)
        sigma = float(np.median(r)) / CHI3_MEDIAN
        kind = params.robust if it > 3 or params.robust == "none" else "huber"
        if grp is not None and params.joint_weights:
            # heteroscedastic TLS: each joint weighted by its inverse noise variance (robust
            # per-joint scale), and the robust cut-off applied in each joint's own units
            sj = np.array([np.median(r[grp == g]) if np.any(grp == g) else np.median(r) for g in range(n_groups)])
            sj = np.clip(sj / CHI3_MEDIAN, 0.3 * sigma, 3.0 * sigma)
            w = _weights(r / sj[grp] * sigma, sigma, kind, params.robust_k) * (sigma / sj[grp]) ** 2
        else:
            w = _weights(r, sigma, kind, params.robust_k)
        if w.sum() < 3:
            raise StageError(f"{name}: robust fit rejected nearly every joint pair (residual scale {sigma:.3f} m)")
        if grp is not None:
            # prior variance of a joint's relative bias vs the noise of one effective sample
            shrink = params.noise_corr_frames * sigma ** 2 / params.bias_prior_m ** 2
        new, off = _procrustes_offsets(src, dst, w, grp, n_groups, shrink)
        dr = np.linalg.norm(new.rotation - tf.rotation) + np.linalg.norm(new.translation - tf.translation)
        tf = new
        if dr < params.tol and it > 3:
            break
    r = _residual_norms(src, dst, tf, off)
    sigma = float(np.median(r)) / CHI3_MEDIAN
    # what determines the rotation: the points, or with joint offsets their motion
    spread, _axes = _spread(src, w)
    motion = _spread(_joint_centred(src, grp, w, n_groups), w)[0] if grp is not None else spread
    if spread[1] < params.min_spread_m:
        msg = (f"{name}: degenerate pose set - the joints used span only {spread[1] * 100:.1f} cm (RMS) along "
               f"the second principal axis (need {params.min_spread_m * 100:.1f} cm): a nearly collinear set, "
               f"e.g. a subject standing still; the transform would not be trustworthy")
        raise StageError(msg)
    if grp is not None and motion[0] < params.min_motion_m:
        msg = (f"{name}: degenerate pose set - the joints move only {motion[0] * 100:.1f} cm (RMS, about their "
               f"means, along the main direction; need {params.min_motion_m * 100:.1f} cm): a subject standing "
               f"still gives one pose, whose per-view joint biases would tilt the transform unseen")
        raise StageError(msg)
    # information about a rotation about the worst (longest) axis comes from the two others
    w_eff = float(w.sum())
    info = w_eff * (spread[1] ** 2 + spread[2] ** 2)
    rot_std = float(np.degrees(sigma / np.sqrt(max(info, 1e-300))))
    if rot_std > params.max_rotation_std_deg:
        msg = (f"{name}: degenerate pose set - rotation standard error {rot_std:.2f} deg exceeds "
               f"{params.max_rotation_std_deg} deg (residual scale {sigma * 100:.1f} cm, spread "
               f"{spread[0]:.2f}/{spread[1]:.2f}/{spread[2]:.2f} m, {n} pairs)")
        raise StageError(msg)
    post, pos_std, cov, centre_std = _posterior_std(src, w, grp, n_groups, shrink, sigma, params, tf)
    return RigidFit(tf, r, w, sigma, rot_std, spread, motion, it, n, int((w > 0.5).sum()), post, pos_std,
                    cov, w @ src / w.sum(), centre_std)


def _inertia(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """sum_i w_i (|x_i|^2 I - x_i x_i^T): the Gauss-Newton normal matrix of a small rotation."""
    xx = (x * w[:, None]).T @ x
    return np.trace(xx) * np.eye(3) - xx


def _posterior_std(src: np.ndarray, w: np.ndarray, grp: np.ndarray | None, n_groups: int, shrink: float,
                   sigma: float, params: RigidParams, tf: RigidTransform,
                   ) -> tuple[float, float, np.ndarray | None, float]:
    """(rotation std about the worst axis, deg; sensor position std, m; rotation covariance
    (3, 3) rad^2 or None; std of the transformed src centroid, m) of the MAP fit.

    The fit's cost is sum w |r + d|^2 + shrink sum |d|^2; near the optimum its Hessian in a
    small rotation theta is H = H_within (each joint's motion about its own mean) + H_between
    (the joint means, weight lambda_j = W_j shrink / (W_j + shrink)). With per-coordinate
    noise sigma correlated over ``noise_corr_frames`` = k frames, Cov(theta) = k sigma^2 H^-1:
    the between part then carries exactly the prior's per-joint bias variance, which is what
    limits a skeleton-based calibration (a view bias does not average out over time). The
    sensor's position error adds the rotation error times the lever arm (the distance from
    the sensor to the subject) and the mean of the joints' biases (bias_prior / sqrt(joints)
    per coordinate).
    """
    k = max(params.noise_corr_frames, 1.0)
    if grp is None:
        c = w @ src / w.sum()
        h = _inertia(src - c, w)
        bias_c = 0.0
    else:
        h = _inertia(_joint_centred(src, grp, w, n_groups), w)
        ws_j = np.bincount(grp, weights=w, minlength=n_groups)
        pos = ws_j > 0
        means: np.ndarray = np.stack([np.bincount(grp, weights=w * src[:, a], minlength=n_groups)
                                      for a in range(3)], axis=1)
        means = means[pos] / ws_j[pos, None]
        lam = ws_j[pos] * shrink / (ws_j[pos] + shrink) if shrink > 0 else np.zeros(int(pos.sum()))
        if lam.sum() > 0:
            h = h + _inertia(means - lam @ means / lam.sum(), lam)
        bias_c = params.bias_prior_m ** 2 / max(int(pos.sum()), 1)
    try:
        cov = k * sigma ** 2 * np.linalg.inv(h)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf"), None, float("inf")
    rot_var = float(np.max(np.linalg.eigvalsh(cov)))
    lever = float(np.linalg.norm(tf.rotation @ (w @ src / w.sum())))  # sensor -> subject centre, m
    centre_var = 3.0 * bias_c + 3.0 * k * sigma ** 2 / max(float(w.sum()), 1.0)
    pos_var = lever ** 2 * rot_var + centre_var
    # the rotation vector's frame: the Hessian is built from src offsets, so cov is in the src
    # frame; R cov R^T puts it in dst (a left perturbation exp([theta]) R)
    return (float(np.degrees(np.sqrt(rot_var))), float(np.sqrt(pos_var)), tf.rotation @ cov @ tf.rotation.T,
            float(np.sqrt(centre_var)))
