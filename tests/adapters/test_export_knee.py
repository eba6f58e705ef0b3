"""The wide CSV's clinical knee flexion columns (``knee_flexion_left_deg``/``_right_deg``):
the angle between thigh and shank by hand, flexion positive, the same in every frame."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.adapters.export import export
from kinlog.io import McapOut, Provenance, input_record
from kinlog.joints import KINECT_V2, role
from kinlog.types import SensorInfo, Skeletons
from tests.conftest import make_raw
from tests.stages.walker_toy import walker

RATE = 30.0


def _flexion_by_hand(pos: np.ndarray, side: str) -> np.ndarray:
    h, k, a = (pos[:, role(KINECT_V2, f"{r}_{side}")] for r in ("hip", "knee", "ankle"))
    u, v = k - h, a - k  # thigh and shank: straight = parallel = 0 deg
    c = np.einsum("ni,ni->n", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@pytest.fixture
def fused(tmp_path, rng):
    world = walker(n=300)
    # the walker's world is y up, x forward; store it in a tilted "camera" frame
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("yx", [70.0, 15.0], degrees=True).as_matrix()
    pos = world @ r.T + [0.3, -0.8, 2.5]
    pos[40:45, role(KINECT_V2, "knee_l")] = np.nan  # 167 ms, longer than the gap bound: stays missing
    t = 1_000_000_000 + np.rint(np.arange(len(pos)) * 1e9 / RATE).astype(np.int64)
    raw = tmp_path / "raw.mcap"
    with McapOut(raw, Provenance("simulate", "sess")) as out:
        out.write_raw(make_raw("kinect3", 6, rng), SensorInfo("kinect3", nominal_rate_hz=RATE))
    p = tmp_path / "fused.mcap"
    with McapOut(p, Provenance("fuse", "sess", inputs=(input_record(raw, "simulate"),))) as out:
        out.write_fused(Skeletons.from_positions("fused", t, pos, "kinect3"), "average",
                        np.full((len(t), len(KINECT_V2)), 2, dtype=np.uint8))
    return p, world


def test_knee_flexion_columns(tmp_path, fused):
    import pandas as pd  # the interop extra, which make installs
    p, world = fused
    export(p, tmp_path / "w.csv", "csv")
    export(p, tmp_path / "lab.csv", "csv", frame="lab")
    df, lab = pd.read_csv(tmp_path / "w.csv"), pd.read_csv(tmp_path / "lab.csv")
    assert list(df.columns[-2:]) == ["knee_flexion_left_deg", "knee_flexion_right_deg"]
    for side, col in (("l", "knee_flexion_left_deg"), ("r", "knee_flexion_right_deg")):
        want = _flexion_by_hand(world, side)
        if side == "l":
            want[40:45] = np.nan
        got = df[col].to_numpy()
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got[~np.isnan(want)], want[~np.isnan(want)], atol=1e-9)
        # the toy's knee sits 5 cm ahead of the hip-ankle line: flexed (positive), never straight
        assert (got[~np.isnan(got)] > 1.0).all()
        np.testing.assert_allclose(lab[col].to_numpy(), got, atol=1e-9, equal_nan=True)
