"""The cross-view decision where only two other sensors have a joint (a 3-sensor rig, or a
joint most sensors of a bigger rig cannot see).

The midpoint of two others cannot out-vote an error in one of them, so the decision looks
at more than their midpoint. Per joint-frame of the judged sensor ``o`` with others ``a`` and
``b`` (all in the reference frame at ``o``'s frame times), the first rule that applies
chooses the *anchor* that ``o`` is then compared with (``|o - anchor|`` against the pass's
thresholds), and is counted as the rule that decided:

1. ``pair``: ``a`` and ``b`` agree (within ``agree_m``): their inverse-variance mean. The
   lower INFERRED threshold then needs the bones' support too: an INFERRED ``o`` whose bones
   fit the session's lengths no worse than ``bone_margin_m`` beyond the better of ``a`` and
   ``b`` is judged with the TRACKED threshold (two others' mean is noisier than a
   consensus of three or more, and the Kinect's guess of a hidden joint is often close);
2. ``majority``: they do not, but ``o`` agrees with one of them: that one (2 of 3 agree, so
   ``o`` is kept and the third sensor is the odd one out);
3. all three disagree:

   a. ``continuity``: the agreed track (the consensus or an agreeing pair of the three, in
      frames where there is one) passes within ``window_frames`` frames before and after:
      its linear interpolation;
   b. ``state``: the Kinect's tracking states differ: ``o`` INFERRED while an other is
      TRACKED -> that other (of two TRACKED, the one whose bones fit better); ``o`` the only
      TRACKED one -> kept;
   c. ``bones``: the subject's own bone lengths (medians over the session and all sensors),
      measured from each candidate to the neighbouring joints' median position: a candidate
      ``bone_margin_m`` better than ``o`` -> that one; ``o`` that much better than both -> kept;
   d. ``window``: each candidate's share of frames in +- ``window_frames`` where it agreed
      with some other sensor: an other ``window_margin`` above ``o``'s -> that one, else kept.

Only the candidates with the best tracking state go on to (c) and (d). Pure numpy.
"""

from __future__ import annotations

import enum

import numpy as np

from kinlog.stages.align.resample import valid_brackets

__all__ = ["RULE_NAMES", "Rule", "bone_error", "decide", "session_bone_lengths", "window_share"]


class Rule(enum.IntEnum):
    """What decided a joint-frame of the cross-view pass (``Deviation.rule``)."""

    NONE = 0  # not compared
    CONSENSUS = 1  # three or more agreeing others
    PAIR = 2
    MAJORITY = 3
    CONTINUITY = 4
    STATE = 5
    BONES = 6
    WINDOW = 7
    UNDECIDED = 8  # all three disagree and no evidence decided: kept


RULE_NAMES = tuple(r.name.lower() for r in Rule if r != Rule.NONE)  # the summary's and report's keys


def session_bone_lengths(positions: list[np.ndarray], ok: list[np.ndarray], bones: np.ndarray) -> np.ndarray:
    """float64 (n_bones,): the median length (m) of each bone over every sensor's frames where
    both its joints are ok (any frame: lengths do not depend on it); NaN for a bone none has.

    positions: per sensor float64 (n_i, J, 3); ok: per sensor bool (n_i, J); bones (n_bones, 2)."""
    out = np.full(len(bones), np.nan)
    for b, (u, v) in enumerate(bones):
        ls = [np.linalg.norm(p[m, u] - p[m, v], axis=1)
              for p, o in zip(positions, ok, strict=True) if (m := o[:, u] & o[:, v]).any()]
        if ls:
            out[b] = float(np.median(np.concatenate(ls)))
    return out


def bone_error(p: np.ndarray, neighbours: np.ndarray, bones: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """float64 (n, J): mean over a joint's bones of ``| |p_j - neighbours_k| - L_jk |`` (m), the
    candidate ``p`` (n, J, 3) against the other ends' positions ``neighbours`` (n, J, 3) and
    the session lengths ``lengths`` (n_bones,); NaN where no bone has both values."""
    nj = p.shape[1]
    keep = np.isfinite(lengths)
    u, v = bones[keep, 0], bones[keep, 1]
    ends, nbrs = np.concatenate([u, v]), np.concatenate([v, u])  # each bone counts for both its joints
    ln = np.concatenate([lengths[keep], lengths[keep]])
    d = np.abs(np.linalg.norm(p[:, ends] - neighbours[:, nbrs], axis=2) - ln)  # (n, 2 * bones)
    f = np.isfinite(d)
    d[~f] = 0.0
    tot = np.zeros((p.shape[0], nj))
    cnt = np.zeros((p.shape[0], nj))
    for c, j in enumerate(ends):  # a few bones per joint: column adds, no scatter
        tot[:, j] += d[:, c]
        cnt[:, j] += f[:, c]
    with np.errstate(invalid="ignore"):
        return np.where(cnt > 0, tot / np.where(cnt > 0, cnt, 1), np.nan)


def window_share(agree: np.ndarray, compared: np.ndarray, half: int) -> np.ndarray:
    """float64 (..., n, J): over frames i-half..i+half (axis -2), the share of compared frames
    in which the candidate agreed with some other sensor; NaN where none was compared."""
    def box(x: np.ndarray) -> np.ndarray:
        c = np.cumsum(x, axis=-2, dtype=np.float64)
        c = np.concatenate([np.zeros_like(c[..., :1, :]), c], axis=-2)
        n = x.shape[-2]
        hi = np.minimum(np.arange(n) + half + 1, n)
        lo = np.maximum(np.arange(n) - half, 0)
        return c[..., hi, :] - c[..., lo, :]
    num, den = box(agree & compared), box(compared)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _track_at(track: np.ndarray, track_ok: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """The agreed track linearly interpolated (by frame index) between its nearest frames
    before and after, each at most ``half`` frames away. (n, J, 3), bool (n, J)."""
    n, nj = track_ok.shape
    prev, nxt = valid_brackets(track_ok)
    rows = np.arange(n)[:, None]
    ok = (prev >= 0) & (nxt < n) & (rows - prev <= half) & (nxt - rows <= half)
    pc, nc = np.clip(prev, 0, n - 1), np.clip(nxt, 0, n - 1)
    cols = np.arange(nj)[None]
    span = (nc - pc).astype(np.float64)
    a = np.where(span > 0, (rows - pc) / np.where(span > 0, span, 1.0), 0.0)
    out = track[pc, cols] + a[..., None] * (track[nc, cols] - track[pc, cols])
    out[~ok] = np.nan
    return out, ok


def decide(o: np.ndarray, o_inf: np.ndarray, a: np.ndarray, b: np.ndarray, a_inf: np.ndarray, b_inf: np.ndarray,
           wa: np.ndarray, wb: np.ndarray, two: np.ndarray, track: np.ndarray, track_ok: np.ndarray,
           bone_err: tuple[np.ndarray, np.ndarray, np.ndarray], share: tuple[np.ndarray, np.ndarray, np.ndarray],
           params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # noqa: ANN001 (CrossViewParams)
    """The anchor and the deciding rule of every joint-frame where exactly two others have the
    joint (``two``, bool (n, J)); arrays are (n, J, 3) positions or (n, J) per joint-frame.

    Args:
        o, a, b: the judged sensor's sample and the two others' (reference frame, m).
        o_inf, a_inf, b_inf: bool, the Kinect reported the sample INFERRED (not TRACKED).
        wa, wb: inverse-variance weights of a and b (> 0).
        two: where the rule applies (o, a and b all valid).
        track, track_ok: the agreed track (consensus or agreeing pair of the three) and where
            it exists (frames of ``o``).
        bone_err: (o, a, b) bone errors (m, NaN: unknown), :func:`bone_error`.
        share: (o, a, b) agreement shares over the window, :func:`window_share`.
        params: CrossViewParams (agree_m, window_frames, bone_margin_m, window_margin).

    Returns:
        (anchor float64 (n, J, 3): NaN outside ``two``, ``o`` itself where a rule kept it;
        rule int8 (n, J), :class:`Rule`, NONE outside ``two``; bones_fit bool (n, J): the
        ``pair`` samples whose bones fit as well as the others', judged with the TRACKED
        threshold even when INFERRED).
    """
    ag = params.agree_m
    d_ab = np.linalg.norm(a - b, axis=-1)
    d_oa = np.linalg.norm(o - a, axis=-1)
    d_ob = np.linalg.norm(o - b, axis=-1)
    rule = np.zeros(two.shape, np.int8)
    anchor = np.full(o.shape, np.nan)

    def put(mask: np.ndarray, r: Rule, value: np.ndarray) -> None:
        mask = mask & (rule == Rule.NONE)
        rule[mask] = r
        anchor[mask] = value[mask]

    with np.errstate(invalid="ignore"):
        put(two & (d_ab <= ag), Rule.PAIR, (wa[..., None] * a + wb[..., None] * b) / (wa + wb)[..., None])
        put(two & (d_oa <= ag) & (d_oa <= d_ob), Rule.MAJORITY, a)
        put(two & (d_ob <= ag), Rule.MAJORITY, b)
        split = two & (rule == Rule.NONE)
        tr, tr_ok = _track_at(track, track_ok, params.window_frames)
        put(split & tr_ok, Rule.CONTINUITY, tr)
        # tracking states: the best state among the three is the credible set
        eo, ea, eb = bone_err
        cred_a = ~a_inf | (o_inf & b_inf)  # a has the best state of the three
        cred_b = ~b_inf | (o_inf & a_inf)
        cred_o = ~o_inf | (a_inf & b_inf)
        left = split & (rule == Rule.NONE)
        a_fits = np.where(cred_b, np.nan_to_num(ea, nan=np.inf) <= np.nan_to_num(eb, nan=np.inf), True)
        put(left & ~cred_o & cred_a & a_fits, Rule.STATE, a)
        put(left & ~cred_o & cred_b, Rule.STATE, b)
        put(left & cred_o & ~cred_a & ~cred_b, Rule.STATE, o)
        # bones, among the credible candidates
        left = split & (rule == Rule.NONE)
        m = params.bone_margin_m
        ea_c = np.where(cred_a, ea, np.nan)
        eb_c = np.where(cred_b, eb, np.nan)
        better_a = ea_c + m < eo
        better_b = eb_c + m < eo
        put(left & better_a & ~(better_b & (eb_c < ea_c)), Rule.BONES, a)
        put(left & better_b, Rule.BONES, b)
        o_best = (eo + m < np.where(cred_a, ea, np.inf)) & (eo + m < np.where(cred_b, eb, np.inf))
        put(left & o_best, Rule.BONES, o)
        # agreement over the surrounding frames, among the credible candidates
        left = split & (rule == Rule.NONE)
        so, sa, sb = share
        sa_c = np.where(cred_a, sa, -np.inf)
        sb_c = np.where(cred_b, sb, -np.inf)
        hi_a = sa_c > so + params.window_margin
        hi_b = sb_c > so + params.window_margin
        put(left & hi_a & (sa_c >= sb_c), Rule.WINDOW, a)
        put(left & hi_b, Rule.WINDOW, b)
        put(left & np.isfinite(so) & (np.isfinite(sa_c) | np.isfinite(sb_c)), Rule.WINDOW, o)
        put(split, Rule.UNDECIDED, o)
        eo_, eab = np.nan_to_num(eo, nan=0.0), np.fmin(ea, eb)
        bones_fit = (rule == Rule.PAIR) & ~(eo_ > np.nan_to_num(eab, nan=np.inf) + m)
    return anchor, rule, bones_fit
