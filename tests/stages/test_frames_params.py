"""LabFrameParams: its declared constraints, checked at their bounds, name ``lab_frame.<field>``."""

from __future__ import annotations

import pytest

from kinlog.errors import ParameterError
from kinlog.params import InvalidParameter
from kinlog.stages.frames import LabFrameParams


@pytest.mark.parametrize(("field", "ok", "bad"), [
    ("stance_band_m", 1e-6, 0.0),
    ("stance_vspeed_m", 1e-6, 0.0),
    ("iterations", 1, 0),
    ("min_stance", 3, 2),
    ("smooth_frames", 1, 0),
    ("min_run", 2, 1),
    ("min_spread_m", 0.0, -1e-6),
    ("max_body_tilt_deg", 90.0, 90.5),
    ("max_body_tilt_deg", 1e-6, 0.0),
])
def test_bounds(field, ok, bad) -> None:
    assert getattr(LabFrameParams(**{field: ok}), field) == ok
    with pytest.raises(InvalidParameter) as ei:
        LabFrameParams(**{field: bad})
    assert ei.value.key == f"lab_frame.{field}" and isinstance(ei.value, ParameterError)


def test_types_and_non_finite() -> None:
    with pytest.raises(InvalidParameter, match="lab_frame.iterations .*integer"):
        LabFrameParams(iterations=2.5)
    with pytest.raises(InvalidParameter, match="lab_frame.stance_band_m"):
        LabFrameParams(stance_band_m=float("inf"))
    assert LabFrameParams() == LabFrameParams(0.03, 0.01, 3, 20, 5, 4, 0.02, 30.0)  # the defaults pass
