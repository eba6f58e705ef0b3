"""``kinlog simulate --joint-set azure_kinect``: the same session in Azure Kinect's 32 joints."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kinlog.adapters.simulate import SimConfig, simulate
from kinlog.adapters.simulate.azure import WEIGHTS, as_azure, positions
from kinlog.io import read_raw, read_truth
from kinlog.joints import AZURE_KINECT, KINECT_V2, V2_TO_AZURE
from kinlog.tasks.simulate import run_simulate
from kinlog.types import Fault


def test_weights_are_affine_so_joints_move_with_the_body(rng) -> None:
    assert all(abs(w.sum() - 1.0) < 1e-12 for _i, w in WEIGHTS)
    v2 = rng.normal(size=(7, 25, 3))
    rot, t = Rotation.from_rotvec([0.3, -1.1, 0.4]).as_matrix(), np.array([0.5, -2.0, 3.0])
    np.testing.assert_allclose(positions(v2 @ rot.T + t), positions(v2) @ rot.T + t, atol=1e-12)


def test_shared_joints_copied_clavicle_halfway(rng) -> None:
    v2 = rng.normal(size=(4, 25, 3))
    v2[1, KINECT_V2.index("ShoulderLeft")] = np.nan
    az = positions(v2)
    for a, b in V2_TO_AZURE.items():
        np.testing.assert_array_equal(az[:, AZURE_KINECT.index(b)], v2[:, KINECT_V2.index(a)])
    c = AZURE_KINECT.index("CLAVICLE_LEFT")
    half = (v2[:, KINECT_V2.index("SpineShoulder")] + v2[:, KINECT_V2.index("ShoulderLeft")]) / 2
    np.testing.assert_allclose(az[[0, 2, 3], c], half[[0, 2, 3]])
    assert np.isnan(az[1, c]).all()  # missing where a part is


def test_states_and_fault_labels_follow_the_parts() -> None:
    res = simulate(SimConfig(duration_s=3.0, seed=4))
    az = as_azure(res)
    for s, raw in res.raws.items():
        a = az.raws[s]
        assert a.joint_set is AZURE_KINECT and a.positions.shape[2] == 32 and az.infos[s].model == "azure_kinect"
        for v2, name in V2_TO_AZURE.items():
            j, k = KINECT_V2.index(v2), AZURE_KINECT.index(name)
            np.testing.assert_array_equal(a.state[..., k], raw.state[..., j])
            np.testing.assert_array_equal(az.truth.faults[s][:, k], res.truth.faults[s][:, j])
        c = AZURE_KINECT.index("CLAVICLE_LEFT")
        sh, ch = KINECT_V2.index("ShoulderLeft"), KINECT_V2.index("SpineShoulder")
        np.testing.assert_array_equal(a.state[..., c], np.minimum(raw.state[..., sh], raw.state[..., ch]))
        np.testing.assert_array_equal(az.truth.faults[s][:, c], res.truth.faults[s][:, sh] | res.truth.faults[s][:, ch])
    assert any((az.truth.faults[s] & np.uint16(Fault.GROSS)).any() for s in az.raws)


def test_written_session_reads_back_as_azure(tmp_path) -> None:
    cfg = SimConfig(duration_s=2.0, seed=5)
    summary = run_simulate(cfg, tmp_path / "raw.mcap", joint_set="azure_kinect")
    assert summary["joint_set"] == "azure_kinect"
    raws, truth = read_raw(tmp_path / "raw.mcap"), read_truth(tmp_path / "raw.mcap")
    ref = as_azure(simulate(cfg))
    for s, r in raws.items():
        assert r.joint_set.name == "azure_kinect"
        np.testing.assert_array_equal(r.positions, ref.raws[s].positions)
    assert truth.joint_set.name == "azure_kinect" and truth.world.shape[1] == 32
