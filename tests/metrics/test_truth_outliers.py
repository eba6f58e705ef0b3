"""The outlier scoring definition the clean stage is judged by (kinlog.metrics.truth), hand-counted."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.joints import KINECT_V2 as JS
from kinlog.metrics.truth import (
    headline_outlier_score,
    reasons_in_raw_labels,
    strict_outlier_score,
)
from kinlog.types import Correction, Fault, Reason, Skeletons

G = int(Fault.GROSS)


def test_headline_recall_over_injected_precision_over_gross():
    R = Reason
    reason = np.array([[R.OK, R.SIGMA3, R.PHASE, R.MISSING],
                       [R.VELOCITY, R.OK, R.OK, R.STRUCTURE],
                       [R.OK, R.REGION, R.OK, R.OK]], dtype=np.uint8)
    faults = np.array([
        [G | Fault.OCCLUDED_DRIFT, G, G | Fault.OCCLUDED_SNAP, G | Fault.SPIKE],  # (0,1): a noise tail
        [Fault.NONE, G, Fault.OCCLUDED_DRIFT, G | Fault.SPIKE],                 # (1,2): drift under 10 cm
        [G | Fault.SPIKE, Fault.NONE, Fault.NONE, Fault.LEG_SWAP],
    ], dtype=np.uint16)
    # called (present): (0,1) (0,2) (1,0) (1,3) (2,1); (0,3) is MISSING
    # precision positive = GROSS: (0,1) noise tail counts as right, (0,2), (1,3) right; (1,0), (2,1) wrong
    # recall positive = GROSS & injected cause: (0,0) drift, (0,2) snap, (1,3) spike, (2,0) spike;
    #   (0,1) and (1,1) are noise tails (not injected), (1,2) drift under 10 cm (not gross)
    h = headline_outlier_score(reason, faults)
    assert (h.tp, h.fp, h.fn, h.tp_recall) == (3, 2, 2, 2)
    assert h.precision == pytest.approx(3 / 5) and h.recall == pytest.approx(2 / 4)
    # strict: GROSS both ways: positives (0,0) (0,1) (0,2) (1,1) (1,3) (2,0)
    s = strict_outlier_score(reason, faults)
    assert (s.tp, s.fp, s.fn) == (3, 2, 3)
    assert s.precision == pytest.approx(3 / 5) and s.recall == pytest.approx(3 / 6)
    # sums keep the two definitions apart
    tot = h + h
    assert tot.recall == pytest.approx(0.5) and (tot.tp, tot.tp_recall) == (6, 4)


def test_reasons_back_in_raw_label_order():
    n = 2
    reason = np.zeros((n, len(JS)), dtype=np.uint8)
    kl, kr = JS.index("KneeLeft"), JS.index("KneeRight")
    reason[:, kl] = Reason.SIGMA3  # the cleaner rejected its (relabelled) left knee in both frames
    corr = np.array([Correction.LEG_SWAP, 0], dtype=np.uint8)
    sk = Skeletons(sensor="kinect1", t_ns=np.arange(n, dtype=np.int64), positions=np.full((n, len(JS), 3), np.nan),
                   valid=reason == Reason.OK, reason=reason, state=np.full((n, len(JS)), 2, np.uint8),
                   correction=corr, body_id=np.ones(n, np.uint64), frame="kinect1", joint_set=JS)
    raw = reasons_in_raw_labels(sk)
    # frame 0 was swapped: what the cleaner calls the left knee is the raw right-knee label
    assert raw[0, kr] == Reason.SIGMA3 and raw[0, kl] == Reason.OK
    assert raw[1, kl] == Reason.SIGMA3 and raw[1, kr] == Reason.OK
