"""Issue 15's end-to-end check of the reference comparison, through the user's path: the
simulator's truth written as a TRC (kinlog's TRC writer, in mm, in a lab frame of its own, at
100 Hz on a clock that starts at the file's first frame) with 2 mm Gaussian noise per
coordinate, imported with ``kinlog import trc FILE -o S/`` and compared by ``kinlog report S/``.

What is asserted (measured figures in docs/report.md, "Checked on the simulator"):
- clock and transform GIVEN (``--reference-offset-ms``, ``--reference-transform``): every fusion
  method's joint RMSE against the reference equals its RMSE against the truth within 1 mm;
- both ESTIMATED (the default): the fitted transform also absorbs the fused skeleton's own
  constant rigid error (a common offset/tilt of the whole fused body is indistinguishable from a
  frame change), so the comparison measures the error left after the fusion's best constant
  rigid motion: the kinlog fusion's RMSE against the reference equals its truth RMSE with that
  rigid part removed within 1 mm, and every method is within -2 / +1 mm of its truth RMSE.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from kinlog.adapters.trc import trc_text
from kinlog.metrics import truth as tm
from kinlog.stages.align.rigid import weighted_procrustes
from kinlog.types import Skeletons
from tests.conftest import command_app
from tests.report.test_reference import LAB, _write_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

SEEDS = (3, 11)  # 3: the largest common rigid error of the fusion among 15b's seeds; 11: a fresh one
SECONDS = 20.0
RATE_HZ = 100.0
START_S = 0.0  # the mocap recording's first frame, true time (its own clock starts there): it covers
# every Kinect frame (a shorter reference leaves frames out, and AWF's heavy-tailed errors then
# move its RMSE by > 1 mm on seed 11)


def _truth_trc(truth, path: Path, rng: np.random.Generator) -> int:
    """The truth, LAB frame, 2 mm noise, written with kinlog's TRC writer; returns the true
    time (ns) of the file's first frame."""
    t = np.arange(int(START_S * 1e9), int(truth.t_ns[-1]), int(1e9 / RATE_HZ), dtype=np.int64)
    pos = LAB.apply(tm.truth_at(truth, t)) + rng.normal(0.0, 0.002, (len(t), truth.world.shape[1], 3))
    sk = Skeletons.from_positions("mocap", t, pos, "lab", truth.joint_set)
    path.write_text(trc_text(sk, RATE_HZ, "mm", path.name))
    return int(t[0])


def _cli(*args: str):
    import kinlog.cli.importers as imp
    import kinlog.cli.report as rep

    res = CliRunner().invoke(command_app(imp, rep), list(args))
    assert res.exit_code == 0, (res.output, res.exception)
    return res


@pytest.fixture(scope="module", params=SEEDS)
def e2e(request, tmp_path_factory):
    seed = request.param
    base = tmp_path_factory.mktemp(f"trc_e2e_{seed}")
    folder = base / "s"
    res, ref, fused = _write_session(folder, seed=seed, seconds=SECONDS)
    trc = base / "mocap.trc"
    t0 = _truth_trc(res.truth, trc, np.random.default_rng(100 + seed))
    _cli("import", "trc", str(trc), "-o", str(folder))
    assert (folder / "reference.mcap").is_file()
    _cli("report", str(folder), "--no-figures", "--no-rrd")
    estimated = json.loads((folder / "report.json").read_text())
    # the true clock offset (reference time - fused time) and transform (lab -> reference sensor)
    h, true_t = res.truth.host_t_ns[ref], res.truth.true_t_ns[ref]
    offset_ns = (int(true_t[0]) - t0) - int(h[0])
    # (both recordings start at the same instant here, so the clock search is centred on the
    # answer; an off-centre start is test_reference.py's)
    assert abs(estimated["reference"]["alignment"]["clock_offset_ns"] - offset_ns) < 5e6
    tf = res.truth.poses[ref].inverse().compose(LAB.inverse())
    tf_p = base / "tf.json"
    tf_p.write_text(json.dumps({"rotation": tf.rotation.tolist(), "translation_m": tf.translation.tolist()}))
    _cli("report", str(folder), "--no-figures", "--no-rrd", "--reference-offset-ms", repr(offset_ns / 1e6),
         "--reference-transform", str(tf_p))
    given = json.loads((folder / "report.json").read_text())
    return seed, res, ref, fused, estimated, given


def _methods(data):
    out = {m: e["joint_rmse_m"] for m, e in data["methods"].items() if e.get("joint_rmse_m") is not None}
    assert {"kinlog", "RO+AF", "RO+AWF", "AWF"} <= set(out), sorted(out)
    return out


def test_the_trc_went_in_as_the_reference(e2e):
    _, _, _, _, est, given = e2e
    for data in (est, given):
        r = data["reference"]
        assert "error" not in r, r.get("error")
        assert r["source"] == "mocap.trc" and r["rate_hz"] == pytest.approx(RATE_HZ)
        assert len(r["joints"]) == 25
    assert given["reference"]["alignment"]["clock_method"] == "given"
    assert given["reference"]["alignment"]["transform_method"] == "given"
    assert est["reference"]["alignment"]["transform_method"] == "estimated"


def test_given_clock_and_transform_give_the_truth_rmse_within_1_mm(e2e):
    seed, _, _, _, _, given = e2e
    for m, truth_rmse in _methods(given).items():
        got = given["reference"]["methods"][m]["joint_rmse_m"]
        assert abs(got - truth_rmse) < 0.001, (seed, m, got, truth_rmse)


def _rigid_removed_rmse(truth, ref: str, sk: Skeletons) -> float:
    """RMSE of ``sk`` against the truth after the best constant rigid motion of the truth
    onto it (what an estimated reference transform cannot tell from a frame change)."""
    tr = tm.truth_in_frame(truth, ref, sk.t_ns)
    ok = sk.valid & np.isfinite(tr).all(axis=2) & np.isfinite(sk.positions).all(axis=2)
    fit = weighted_procrustes(tr[ok], sk.positions[ok])
    return float(np.sqrt(np.mean(np.sum((fit.apply(tr[ok]) - sk.positions[ok]) ** 2, axis=1))))


def test_estimated_transform_measures_the_error_beyond_the_fusions_rigid_part(e2e):
    seed, res, ref, fused, est, _ = e2e
    r = est["reference"]
    assert r["alignment"]["clock_method"] == "estimated"
    truth_rmse = _methods(est)
    got = r["methods"]["kinlog"]["joint_rmse_m"]
    rigid_removed = _rigid_removed_rmse(res.truth, ref, fused)
    assert rigid_removed < truth_rmse["kinlog"]
    assert abs(got - rigid_removed) < 0.001, (seed, got, rigid_removed, truth_rmse["kinlog"])
    for m, e in truth_rmse.items():
        g = r["methods"][m]["joint_rmse_m"]
        assert e - 0.002 < g < e + 0.001, (seed, m, g, e)
