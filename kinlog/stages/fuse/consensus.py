"""Cross-view consistency (beyond the paper): frame-local rejection of a sensor's joint that
disagrees with the other sensors.

Per-sensor cleaning (the paper's Algorithm 1) cannot see a camera that mis-tracks a limb
consistently: the real NTU set has one camera placing the left arm 42-49 cm from where the other
two put it, in almost every frame, with steady bone lengths, so its samples form one tight cluster.
Only a comparison across views exposes it.

Rule, per frame and joint, over the sensors valid there (``n`` of them):

- ``n >= min_sensors`` (3): the consensus is the coordinate-wise median; a sensor farther than
  ``max_dev_m`` from it is rejected. The median of 3 is the middle value per axis, so one bad
  sensor out of 3 is caught; two bad sensors out of 3 that agree with each other win (a
  majority cannot be outvoted by geometry alone). If every sensor is beyond ``max_dev_m``
  (no consensus at all) none is rejected and the joint is counted as ambiguous.
- ``n == 2`` and the two are more than ``2 * max_dev_m`` apart (each is ``max_dev_m`` from the
  midpoint): with ``two_sensors="keep"`` (default) neither can be blamed, both are kept and the
  joint is ambiguous (the fused joint is marked INFERRED, a low-confidence flag); with
  ``"state"`` the one with the worse tracking state is rejected (equal states: ambiguous).
- ``n == 1``: nothing to compare with; kept.

Works on one frame or many: arrays have leading shape ``(...)`` before ``(n_sensors, n_joints)``.
"""

from __future__ import annotations

import numpy as np

from kinlog.stages.fuse.params import ConsensusParams
from kinlog.stages.robust import masked_median

__all__ = ["cross_view_check", "masked_median"]


def cross_view_check(
    x: np.ndarray, valid: np.ndarray, state: np.ndarray, params: ConsensusParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the rule above.

    Args:
        x: float64 (..., n_sensors, n_joints, 3), reference frame, metres.
        valid: bool (..., n_sensors, n_joints).
        state: uint8 (..., n_sensors, n_joints), TrackingState codes.
        params: thresholds.

    Returns:
        (rejected bool (..., n_sensors, n_joints), ambiguous bool (..., n_joints)).
    """
    n = valid.sum(axis=-2)  # (..., n_joints)
    med = masked_median(x, valid)
    diff = x - med[..., None, :, :]
    dev2 = np.einsum("...k,...k->...", diff, diff)  # squared distance (..., s, j); NaN if invalid
    lim2 = params.max_dev_m**2
    far = valid & (dev2 > lim2)
    many = n >= params.min_sensors
    all_far = many & (far.sum(axis=-2) == n) & (n > 0)
    rejected = far & (many & ~all_far)[..., None, :]
    ambiguous = all_far.copy()

    # exactly two valid sensors: the midpoint is the median, both are at dev = d / 2
    two = (n == 2) & (np.where(valid, dev2, 0.0).max(axis=-2) > lim2)
    if two.any() and params.two_sensors == "keep":
        ambiguous |= two
    elif two.any():
        st = np.where(valid, state.astype(np.int16), -1)
        best = st.max(axis=-2)  # (..., j)
        worst_valid = np.where(valid, st, 99).min(axis=-2)
        differ = two & (best > worst_valid)
        rejected |= differ[..., None, :] & valid & (st < best[..., None, :])
        ambiguous |= two & ~differ
    return rejected, ambiguous
