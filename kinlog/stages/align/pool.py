"""A rig calibration pooled over many sessions of the same sensors (``kinlog calibrate``).

One session's skeletons cannot pin a sensor's rotation much better than ~0.4 deg: each view
has its own per-joint bias (where the Kinect puts a joint on the surface it sees), which
does not average out over time (docs/align.md, issue 5). A lab's sensors stay put across
sessions while every session brings a new subject and new biases, so pooling averages them
down. The pooled fit is ONE errors-in-both rigid fit (:func:`kinlog.stages.align.rigid.fit_rigid`)
over the pairs of every session together, with a free (MAP-shrunk) offset per (session,
joint): the same model as a session's own fit, with more independent biases. Its posterior
standard errors then fall as 1/sqrt(sessions) exactly when the biases are independent
across sessions; a bias component shared by every session (the same viewpoint seeing the
same body parts) stays, and shows in the benchmark's error / std ratio.

Each session's own fit is compared with the pool of the other sessions: the difference of
their rotation vectors under the sum of their posterior covariances, and the difference of
where they put the session's subject centre (the point a skeleton fit pins independently of
its rotation) under the sum of those variances, give a chi-square with 6 degrees of freedom
(computed against the whole pool with the difference of the covariances, which is the same
statistic in the linear Gaussian case and needs no refit per session).
A sensor whose sessions disagree beyond ``max_disagreement_chi2`` is refitted without the
worst one, repeatedly; what is left out is named (``kinect2 moved between sessions s07 and
s08`` when the sessions left out are all the ones after, or before, a point in the order).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from kinlog.errors import ParameterError, StageError
from kinlog.params import Interval, Params, param
from kinlog.stages.align.params import RigidParams
from kinlog.stages.align.rigid import RigidFit, fit_rigid
from kinlog.stages.align.transforms import usable
from kinlog.types import RigidTransform, Skeletons

log = logging.getLogger(__name__)

# chi-square(6) quantile 1 - 1e-4 is 27.9; the fits' errors / stds have somewhat heavier tails
# than a Gaussian (issue 5: 90th percentile 1.6 on clocks), so the default is a little above.
DEFAULT_MAX_CHI2 = 36.0


@dataclass(frozen=True)
class PoolParams(Params):
    """Parameters of the pooled rig calibration.

    Attributes:
        rigid: the rigid fit's parameters (the align stage's ``[align.rigid]``).
        max_disagreement_chi2: a session's own fit of a sensor disagrees with the pool of
            the others when its chi-square (6 dof: rotation and subject-centre position,
            each under the sum of both fits' posterior covariances) exceeds this.
            A finite number > 0.
        min_sessions: fewest sessions a sensor's pool keeps; below it nothing is left out.
            An integer >= 1.
    """

    rigid: RigidParams = param(factory=RigidParams)
    max_disagreement_chi2: float = param(DEFAULT_MAX_CHI2, Interval(float, 0, None, closed="neither", finite=True))
    min_sessions: int = param(2, Interval(int, 1, None))


@dataclass(frozen=True, eq=False)
class Pairs:
    """One sensor's joint pairs with the reference in one session.

    Attributes:
        src: float64 (n, 3), the sensor's joints in its own frame, m.
        dst: float64 (n, 3), the reference's joints at the same reference times, m.
        joint: int (n,), joint index of each pair.
        n_frames: distinct frames the pairs come from.
    """

    src: np.ndarray
    dst: np.ndarray
    joint: np.ndarray
    n_frames: int


@dataclass(frozen=True, eq=False)
class SessionCheck:
    """One session's own fit of one sensor against the pool of the other sessions.

    Attributes:
        session: session name; sensor: sensor name.
        rotation_deg: angle between the two rotations, deg.
        centre_m: distance between where the two put the session's subject centre, m.
        chi2: the 6-dof disagreement statistic; disagrees: chi2 > the limit.
        rotation_std_deg, centre_std_m: the session fit's own standard errors.
    """

    session: str
    sensor: str
    rotation_deg: float
    centre_m: float
    chi2: float
    disagrees: bool
    rotation_std_deg: float
    centre_std_m: float


@dataclass(frozen=True, eq=False)
class SensorPool:
    """The pooled calibration of one sensor.

    Attributes:
        fit: the pooled RigidFit (transform sensor -> reference, posterior standard errors).
        sessions: the sessions pooled; excluded: the sessions left out (they disagree).
        checks: one SessionCheck per session (against the pool of the others).
        finding: one sentence naming what was left out and why ('' when nothing was).
    """

    sensor: str
    fit: RigidFit
    sessions: tuple[str, ...]
    excluded: tuple[str, ...]
    checks: tuple[SessionCheck, ...]
    finding: str = ""


@dataclass(frozen=True, eq=False)
class RigPool:
    """A pooled rig calibration: reference, per-sensor pools, findings in session order."""

    reference: str
    sessions: tuple[str, ...]
    sensors: dict[str, SensorPool]
    findings: tuple[str, ...]


def session_pairs(aligned: dict[str, Skeletons], transforms: dict[str, RigidTransform], reference: str,
                  rp: RigidParams) -> dict[str, Pairs]:
    """Every non-reference sensor's pairs with the reference in one aligned session.

    aligned: sensor -> Skeletons in the reference frame on the reference timeline (align's
        output); transforms: sensor -> the sensor -> reference transform align used (its
        ``/calibration``): its inverse gives the sensor's resampled joints back in its own
        frame. Pairs are joint-frames valid (and, with ``rp.tracked_only``, TRACKED) in both,
        at most ~``rp.max_pairs`` per sensor (every k-th frame), as align's own fit takes them.
    Raises StageError naming a sensor without a transform.
    """
    ref = aligned[reference]
    out = {}
    for s, sk in aligned.items():
        if s == reference:
            continue
        if s not in transforms:
            raise StageError(f"{s}: no calibration to undo")
        ok = usable(sk, rp) & usable(ref, rp)
        n_ok = int(ok.sum())
        if n_ok > rp.max_pairs:
            k = -(-n_ok // rp.max_pairs)
            ok &= (np.arange(ok.shape[0]) % k == 0)[:, None]
        src = transforms[s].inverse().apply(sk.positions[ok])
        joint = np.broadcast_to(np.arange(sk.n_joints), ok.shape)[ok]
        out[s] = Pairs(src, ref.positions[ok], joint.copy(), int(ok.any(axis=1).sum()))
    return out


def _fit_sessions(pairs: list[Pairs], rp: RigidParams, name: str) -> RigidFit:
    """One fit over several sessions' pairs, with one offset group per (session, joint)."""
    n_j = max(int(p.joint.max()) + 1 if p.joint.size else 0 for p in pairs)
    src = np.concatenate([p.src for p in pairs])
    dst = np.concatenate([p.dst for p in pairs])
    joint = np.concatenate([p.joint + i * n_j for i, p in enumerate(pairs)])
    return fit_rigid(src, dst, rp, name=name, n_frames=sum(p.n_frames for p in pairs), joint=joint)


def _disagreement(a: RigidFit, pool: RigidFit, n_pool: int, inside: bool) -> tuple[float, float, float]:
    """(rotation angle deg, centre distance m, chi-square with 6 dof) of a session's own fit
    ``a`` against the pooled fit, at ``a``'s subject centre.

    When the session is part of the pool (``inside``), the difference of an estimate and an
    efficient pool containing it has covariance C_a - C_pool, and the statistic equals the
    one against the pool of the OTHER sessions with C_a + C_others (linear Gaussian case),
    without refitting the pool once per session. Outside, C_a + C_pool.
    """
    ra, rb = a.transform, pool.transform
    phi = Rotation.from_matrix(ra.rotation @ rb.rotation.T).as_rotvec()
    c = a.centre_m if a.centre_m is not None else np.zeros(3)
    dc = ra.apply(c) - rb.apply(c)
    angle, dist = float(np.degrees(np.linalg.norm(phi))), float(np.linalg.norm(dc))
    if a.rotation_cov is None or pool.rotation_cov is None:
        return angle, dist, float("nan")
    sign = -1.0 if inside else 1.0
    cov = a.rotation_cov + sign * pool.rotation_cov
    var_c = a.centre_std_m ** 2 + sign * pool.centre_std_m ** 2
    # the pool's errors are estimates too: never let the difference's variance fall below
    # what the other sessions alone would leave (a session is at most 1/n of the pool)
    floor = 1.0 - 1.0 / max(n_pool, 2) if inside else 1.0
    w, v = np.linalg.eigh(cov)
    wa = np.linalg.eigvalsh(a.rotation_cov)
    w = np.maximum(w, floor * float(wa.min()))
    chi_r = float(((v.T @ phi) ** 2 / w).sum())
    var_c = max(var_c, floor * a.centre_std_m ** 2) / 3.0  # per coordinate
    return angle, dist, chi_r + float(dc @ dc) / var_c


def _finding(sensor: str, names: tuple[str, ...], excluded: set[str], checks: dict[str, SessionCheck]) -> str:
    if not excluded:
        return ""
    idx = sorted(names.index(s) for s in excluded)
    n = len(names)
    worst = max(excluded, key=lambda s: checks[s].chi2)
    how = (f"(session {worst}: {checks[worst].rotation_deg:.2f} deg, {checks[worst].centre_m * 100:.1f} cm from "
           f"the pool, chi2 {checks[worst].chi2:.0f})")
    if idx == list(range(idx[0], n)) and idx[0] > 0:
        return (f"{sensor} moved between sessions {names[idx[0] - 1]} and {names[idx[0]]}: its fits from "
                f"{names[idx[0]]} on disagree with the earlier sessions beyond their errors {how}; the rig "
                f"calibration keeps the earlier pose")
    if idx == list(range(0, idx[-1] + 1)) and idx[-1] < n - 1:
        return (f"{sensor} moved between sessions {names[idx[-1]]} and {names[idx[-1] + 1]}: its fits up to "
                f"{names[idx[-1]]} disagree with the later sessions beyond their errors {how}; the rig "
                f"calibration keeps the later pose")
    listed = ", ".join(names[i] for i in idx)
    return (f"{sensor}: its fit in session(s) {listed} disagrees with the other sessions beyond their errors "
            f"{how}; left out")


def pool_sensor(sensor: str, names: tuple[str, ...], pairs: list[Pairs], params: PoolParams) -> SensorPool:
    """Pool one sensor over sessions (``names[i]`` <-> ``pairs[i]``, in session order).

    Raises StageError naming the sensor and session when a session's own fit is degenerate
    (too few pairs, no motion).
    """
    rp = params.rigid
    own = [fit_rigid(p.src, p.dst, rp, name=f"{sensor} in session {n}", n_frames=p.n_frames, joint=p.joint)
           for n, p in zip(names, pairs, strict=True)]
    keep = list(range(len(names)))
    fit = _fit_sessions([pairs[i] for i in keep], rp, f"{sensor} pooled")

    def checks_of(pool: RigidFit) -> dict[int, tuple[float, float, float]]:
        if len(keep) < 2:
            return {i: (0.0, 0.0, 0.0) if i in keep else _disagreement(own[i], pool, len(keep), False)
                    for i in range(len(names))}
        return {i: _disagreement(own[i], pool, len(keep), i in keep) for i in range(len(names))}

    checks = checks_of(fit)
    # leave out the worst-disagreeing session and refit, while one disagrees
    while len(keep) > params.min_sessions:
        worst = max(keep, key=lambda i: checks[i][2] if np.isfinite(checks[i][2]) else -1.0)
        if not checks[worst][2] > params.max_disagreement_chi2:
            break
        keep.remove(worst)
        fit = _fit_sessions([pairs[i] for i in keep], rp, f"{sensor} pooled")
        checks = checks_of(fit)
    sc = {names[i]: SessionCheck(names[i], sensor, checks[i][0], checks[i][1], checks[i][2],
                                 bool(checks[i][2] > params.max_disagreement_chi2) or i not in keep,
                                 own[i].posterior_rotation_std_deg, own[i].centre_std_m)
          for i in range(len(names))}
    excluded = {names[i] for i in range(len(names)) if i not in keep}
    finding = _finding(sensor, names, excluded, sc)
    still = [names[i] for i in keep if sc[names[i]].disagrees]
    if still:  # too few sessions left to tell which one moved
        finding = (finding + "; " if finding else "") + (
            f"{sensor}: sessions {', '.join(still)} still disagree beyond their errors with only "
            f"{len(keep)} left (min_sessions {params.min_sessions}): too few to tell which pose is right")
    return SensorPool(sensor, fit, tuple(names[i] for i in keep), tuple(sorted(excluded, key=names.index)),
                      tuple(sc[n] for n in names), finding)


def pool_rig(sessions: dict[str, dict[str, Pairs]], reference: str, params: PoolParams | None = None) -> RigPool:
    """Pool every sensor of a rig over sessions.

    sessions: session name -> sensor -> Pairs (:func:`session_pairs`), in session order; every
        session must have the same sensors. Raises StageError naming the session whose
        sensors differ, or a sensor/session whose fit is degenerate; ParameterError for
        fewer than one session.
    """
    params = params or PoolParams()
    names = tuple(sessions)
    if not names:
        raise ParameterError("calibrate: no sessions to pool")
    first = set(sessions[names[0]])
    for n in names[1:]:
        if set(sessions[n]) != first:
            extra = sorted(set(sessions[n]) ^ first)
            raise StageError(f"session {n}: sensors {sorted(sessions[n])} differ from session {names[0]}'s "
                             f"{sorted(first)} (in one but not the other: {', '.join(extra)}): not one rig")
    pools = {s: pool_sensor(s, names, [sessions[n][s] for n in names], params) for s in sorted(first)}
    findings = [p.finding for p in pools.values() if p.finding]
    # every sensor disagreeing in the same session: more likely the reference moved
    if len(pools) >= 2:
        for n in names:
            if all(n in p.excluded for p in pools.values()):
                findings.append(f"every sensor disagrees with the pool in session {n}: the reference {reference} "
                                f"(or the whole rig) probably moved")
    for f in findings:
        log.warning("%s", f)
    return RigPool(reference, names, pools, tuple(findings))
