"""The whole pipeline on real multi-Kinect v2 data (NTU RGB+D, three cameras at once).

Reads ../shared/data/ntu/ beside the repository; skipped (with the reason) when it is absent.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

import pytest

from tests.conftest import NTU_DIR, REPO, rerun_cli

pytestmark = pytest.mark.integration


def _kinlog(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "kinlog.cli", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def ntu_session(tmp_path_factory):
    files = sorted(NTU_DIR.glob("*.skeleton")) if NTU_DIR.is_dir() else []
    if len(files) < 2:
        pytest.skip(f"real NTU RGB+D files not found in {NTU_DIR} (not shipped with the repository)")
    session = tmp_path_factory.mktemp("ntu")
    r = _kinlog("import", "ntu", *map(str, files), "-o", str(session / "raw.mcap"))
    assert r.returncode == 0, r.stderr
    r = _kinlog("run", str(REPO / "pipelines" / "ntu.toml"), str(session))
    assert r.returncode == 0, r.stdout + r.stderr
    return session, json.loads((session / "report.json").read_text())


def test_fusion_beats_average_on_real_data(ntu_session):
    _, report = ntu_session
    methods = report["methods"]
    kin, avg = methods["kinlog"], methods["RO+AF"]
    # truth-free accuracy: leave-one-sensor-out error below the average's
    assert kin["loo_rmse_m"] < avg["loo_rmse_m"]
    # the paper's measure: median bone-length spread no higher than the average's
    med = {m: statistics.median(v for v in methods[m]["bone_length_std_m"].values() if v is not None)
           for m in ("kinlog", "RO+AF")}
    assert med["kinlog"] <= med["RO+AF"]
    assert kin["coverage"] >= 0.99
    # no truth on real data: the truth block and truth metrics are absent or null
    assert report.get("truth") in (None, {})
    assert kin.get("joint_rmse_m") is None


def test_mis_tracked_arm_is_unusable_or_rejected(ntu_session):
    """C002 places the left arm 42-49 cm off, marked inferred (dataset README): it must not
    reach the fused result unchecked - cleaning marks it unusable or cross-view rejects it."""
    session, report = ntu_session
    share = report["sensors"]["kinect2"]["cleaned"]["outlier_share"]
    from kinlog.io import read_weights

    w = read_weights(session / "fused.mcap")
    k2 = w.sensors.index("kinect2")
    from kinlog.joints import KINECT_V2

    for joint in ("ElbowLeft", "WristLeft", "HandLeft"):
        j = KINECT_V2.index(joint)
        used = float((w.weights[:, k2, j] > 0).mean())
        assert share[joint] is None or share[joint] > 1 / 3 or used < 0.5, (joint, share[joint], used)


def test_rrd_files_verify(ntu_session):
    session, _ = ntu_session
    exe = rerun_cli()
    if exe is None:
        pytest.skip("rerun CLI not found (it ships with rerun-sdk)")
    rrds = sorted(session.glob("*.rrd"))
    assert {p.name for p in rrds} >= {"clean.rrd", "aligned.rrd", "fused.rrd", "report.rrd"}
    r = subprocess.run([exe, "rrd", "verify", *map(str, rrds)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_three_sensor_rig_gets_a_cross_view_pass(ntu_session):
    """Three cameras: no consensus of three others exists, so the two-others rule judges them
    (report.json counts per rule). C002's left thumb and hand tip, placed with its mis-tracked
    arm (dataset README) while the arm joints themselves are already unusable, are rejected
    across views in most frames: the other two cameras agree and C002 is far from them."""
    session, report = ntu_session
    for s, e in report["sensors"].items():
        rules = e["cleaned"]["cross_view_rules"]
        assert rules["consensus"]["decided"] == 0, s
        assert rules["pair"]["decided"] > 0 and rules["majority"]["decided"] >= 0, s
    from kinlog.io import read_skeletons
    from kinlog.joints import KINECT_V2
    from kinlog.types import Reason

    k2 = read_skeletons(session / "clean.mcap", "clean")["kinect2"]
    for joint in ("ThumbLeft", "HandTipLeft"):
        j = KINECT_V2.index(joint)
        assert (k2.reason[:, j] == Reason.CROSS_VIEW).mean() > 0.5, joint
