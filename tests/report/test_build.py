import numpy as np
import pytest

from kinlog.metrics import truth as tm
from kinlog.report.build import (
    _mirrored_frames,
    _Nulls,
    _rmse_vs_truth,
    meaningless_measures,
    outlier_shares,
)
from kinlog.types import Correction, Fault, Reason, Skeletons
from tests.report.conftest import make_truth_and_raws


def _truth_series(sensor="kinect1"):
    _, truth, _, _ = make_truth_and_raws(0, duration_s=3.0)
    host = truth.host_t_ns[sensor]
    pos = tm.truth_in_frame(truth, sensor, host)
    return truth, Skeletons.from_positions(sensor, host, pos, sensor)


def test_sensor_rmse_zero_on_truth_and_mirror_aware():
    truth, sk = _truth_series()
    nulls = _Nulls()
    assert _rmse_vs_truth(truth, sk, "kinect1", "kinect1", "x", nulls) == pytest.approx(0.0, abs=1e-9)
    mirrored = sk.with_(positions=sk.positions[:, sk.joint_set.mirror])
    assert _rmse_vs_truth(truth, mirrored, "kinect1", "kinect1", "x", nulls) > 0.05
    truth.faults["kinect1"][:] |= np.uint16(Fault.MIRRORED)
    flags = _mirrored_frames(truth, mirrored)
    assert flags.all()
    got = _rmse_vs_truth(truth, mirrored, "kinect1", "kinect1", "x", nulls, mirrored=flags)
    assert got == pytest.approx(0.0, abs=1e-9)
    # a cleaner that already relabelled says so: then the labels are right again
    fixed = sk.with_(correction=np.full(sk.n_frames, Correction.MIRRORED, np.uint8))
    assert not _mirrored_frames(truth, fixed).any()


def test_outlier_shares_hand_counted():
    _, sk = _truth_series()
    reason = sk.reason.copy()
    reason[:30, 0] = Reason.SIGMA3  # 30 of n frames
    reason[:, 1] = Reason.UNUSABLE_JOINT  # blanket
    reason[:, 2] = Reason.MISSING
    reported = np.ones_like(sk.valid)
    reported[:, 2] = False
    sk = sk.with_(reason=reason)
    share, unusable, why = outlier_shares(sk, reported, {sk.joint_set.joints[1]: {"rejected": 40, "reported": 100}})
    assert share[0] == pytest.approx(30 / sk.n_frames)
    assert share[1] == pytest.approx(0.4) and unusable[1]
    assert np.isnan(share[2]) and "never reported" in why[2]
    assert not unusable[0] and not unusable[3]
    share, unusable, why = outlier_shares(sk, reported)
    assert np.isnan(share[1]) and unusable[1] and "unusable" in why[1]


def test_meaningless_flags_bone_constraints():
    from dataclasses import dataclass

    @dataclass
    class P:
        method: str = "x"
        bone_length_prior: bool = True

    out = meaningless_measures({"kinlog": P(), "RO+AF": None})
    assert any(m["measure"] == "methods.kinlog.bone_length_std_m" for m in out)
    assert any("infers an occluded limb" in m["why"] for m in out)


def test_meaningless_looks_only_at_the_chosen_methods_options():
    import dataclasses

    from kinlog.stages.fuse.params import FuseParams

    on = FuseParams(method="pairwise-variance")
    off = dataclasses.replace(on, pairwise_variance=dataclasses.replace(
        on.pairwise_variance, cv=dataclasses.replace(on.pairwise_variance.cv, bones=False)))
    out = meaningless_measures({"kinlog": on, "RO+AF": FuseParams(method="average"),
                                "RO+AWF": FuseParams(method="awf-paper"), "other": off})
    flagged = {m["method"] for m in out if m["measure"].startswith("methods.")}
    assert flagged == {"kinlog"}  # the average and the paper's AWF carry kinlog's options unused
