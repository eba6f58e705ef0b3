"""ICC(2,1) of the reference check with realistic stride-to-stride variability: the simulator's
``variable`` gait (step width SD 2 cm, step length SD 1.5 cm, knee range SD 2 deg per step;
SubjectConfig) and its truth, with 2 mm noise in another frame and clock, as the reference.

With the default gait the walker repeats those parameters almost exactly every stride (step
width SD 0.1 mm on the truth), so the ICC, a ratio of between-stride to total variance, is
near 0 however good the agreement (test_reference.py checks the limits there); with the
variability the same limits hold and ICC(2,1) >= 0.9, the knee flexion range included: white
2 mm noise at 100 Hz widens a stride's max - min of the raw knee angle by ~1.2 deg (ICC
0.83-0.86 on seeds 5, 9, 13), a bias that the 6 Hz zero-phase low-pass of every series' knee
flexion (``gait.lowpass_runs``) removes: +0.04 to +0.15 deg, ICC 0.989-0.992 (measured
figures: docs/report.md); 0.997 with a noise-free reference."""

from __future__ import annotations

import numpy as np
import pytest

from kinlog.report import build_report
from tests.report.test_reference import _reference, _write_session

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

PARAMS = ("step_width_m", "step_length_m", "stride_time_s", "cadence_steps_per_min", "knee_flexion_range_deg")


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("refvar") / "s"
    res, _, _ = _write_session(folder, seed=5, seconds=30.0, gait="variable")
    noisy = build_report(folder, reference=_reference(res.truth, np.random.default_rng(5)))
    exact = build_report(folder, reference=_reference(res.truth, _Zero()))
    return noisy.data, exact.data


class _Zero:
    """A stand-in generator whose normal draws are all 0 (the reference without noise)."""

    def normal(self, loc, scale, size):
        return np.zeros(size)


def test_the_truth_varies_from_stride_to_stride(reported):
    p = reported[0]["reference"]["gait"]["parameters"]
    assert 0.01 < p["step_width_m"]["sd"] < 0.03, p["step_width_m"]
    assert 0.008 < p["step_length_m"]["sd"] < 0.025, p["step_length_m"]
    assert 1.0 < p["knee_flexion_range_deg"]["sd"] < 3.5, p["knee_flexion_range_deg"]


def test_icc_of_the_truth_against_the_reference_is_near_1(reported):
    g = reported[0]["reference"]["truth"]["gait_agreement"]
    for p in PARAMS:
        assert g[p]["n"] >= 40, (p, g[p])
        assert g[p]["icc_2_1"] >= 0.9, (p, g[p])
    # the knee range: the noisy reference's wider range is gone after the low-pass (-1.16 deg
    # unfiltered on this seed, +0.15 filtered)
    k = g["knee_flexion_range_deg"]
    assert abs(k["mean_diff"]) < 0.4 and k["sd_diff"] < 0.5, k
    # without the noise the ICC is near 1 and no bias
    k0 = reported[1]["reference"]["truth"]["gait_agreement"]["knee_flexion_range_deg"]
    assert k0["icc_2_1"] >= 0.95 and abs(k0["mean_diff"]) < 0.2, k0


def test_the_limits_of_agreement_stay_as_without_variability(reported):
    # the bounds of test_reference.py's default-gait check
    g = reported[0]["reference"]["truth"]["gait_agreement"]
    sw, sl = g["step_width_m"], g["step_length_m"]
    assert abs(sw["mean_diff"]) < 0.002 and sw["loa_high"] - sw["loa_low"] < 0.02
    assert abs(sl["mean_diff"]) < 0.005
    assert g["knee_flexion_curve_rmse_deg"]["rmse_mean"] < 1.5
