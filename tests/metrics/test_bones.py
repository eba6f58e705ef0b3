import numpy as np
from scipy.spatial.transform import Rotation

from kinlog.joints import AZURE_KINECT, KINECT_V2, PAPER_TABLE1_BONES
from kinlog.metrics.bones import (
    bone_length_std,
    bone_lengths,
    bone_table,
    nanstd,
    table1_bones,
)
from kinlog.testing.walker import FOOT_M, SHANK_M, THIGH_M, Walker


def _walker_cam(seed: int = 0) -> np.ndarray:
    rot = Rotation.random(random_state=seed).as_matrix()
    return Walker(duration_s=5).camera_positions(rot, [0.3, -0.2, 2.5])


def test_bone_table_has_paper_bones_and_every_bone_once():
    table = bone_table(KINECT_V2)
    names = [n for n, _, _ in table]
    assert names[:11] == list(PAPER_TABLE1_BONES)
    assert len(names) == len(KINECT_V2.bones) == 24  # SpineMid-SpineBase is SpineBase-SpineMid
    assert "SpineMid-SpineBase" in names and "SpineBase-SpineMid" not in names
    assert len({frozenset((a, b)) for _, a, b in table}) == 24


def test_azure_bones_use_v2_names():
    names = table1_bones(AZURE_KINECT)
    assert names == list(PAPER_TABLE1_BONES)
    all_names = [n for n, _, _ in bone_table(AZURE_KINECT)]
    assert "HipLeft-KneeLeft" in all_names and "SpineShoulder-CLAVICLE_LEFT" in all_names


def test_constant_bones_have_zero_spread_and_known_length():
    pos = _walker_cam()
    names, lengths = bone_lengths(pos, KINECT_V2)
    i = names.index("HipLeft-KneeLeft")
    np.testing.assert_allclose(lengths[:, i], THIGH_M, atol=1e-12)
    np.testing.assert_allclose(lengths[:, names.index("KneeRight-AnkleRight")], SHANK_M, atol=1e-12)
    np.testing.assert_allclose(lengths[:, names.index("AnkleLeft-FootLeft")], FOOT_M, atol=1e-12)
    std = bone_length_std(pos, KINECT_V2)
    assert max(std.values()) < 1e-12


def test_known_spread():
    pos = _walker_cam(1)
    # move the left elbow 2 cm further along its bone in every other frame: lengths 0.28 / 0.30
    sh, el = KINECT_V2.index("ShoulderLeft"), KINECT_V2.index("ElbowLeft")
    d = pos[:, el] - pos[:, sh]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pos[::2, el] += 0.02 * d[::2]
    std = bone_length_std(pos, KINECT_V2)
    assert abs(std["ShoulderLeft-ElbowLeft"] - 0.01) < 1e-3  # alternating +-0.01 around 0.29
    # only the bones touching the elbow moved
    moved = {k for k, v in std.items() if v > 1e-9}
    assert moved == {"ShoulderLeft-ElbowLeft", "ElbowLeft-WristLeft"}


def test_never_valid_bone_is_nan_not_zero():
    pos = _walker_cam(2)
    valid = np.ones(pos.shape[:2], dtype=bool)
    valid[:, KINECT_V2.index("FootRight")] = False
    std = bone_length_std(pos, KINECT_V2, valid)
    assert np.isnan(std["AnkleRight-FootRight"])
    assert np.isfinite(std["AnkleLeft-FootLeft"])


def test_nanstd_matches_numpy_and_needs_two_samples():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 4))
    x[rng.random(x.shape) < 0.3] = np.nan
    x[:, 3] = np.nan
    x[7, 3] = 1.0
    got = nanstd(x)
    np.testing.assert_allclose(got[:3], np.nanstd(x[:, :3], axis=0))
    assert np.isnan(got[3])
