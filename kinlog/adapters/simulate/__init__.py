"""The built-in simulator: multi-Kinect treadmill walking with ground truth and labelled faults.

``simulate(SimConfig(...)) -> SimResult``; parameters in ``config.py``, the label conventions
in ``labels.py``, the models and the literature behind each default in ``docs/simulator.md``.
"""

from kinlog.adapters.simulate.config import (
    FAULT_NAMES,
    FaultConfig,
    RigConfig,
    SensorPlacement,
    SimConfig,
    SubjectConfig,
)
from kinlog.adapters.simulate.labels import (
    gross_outlier_mask,
    true_label_index,
    truth_at,
    truth_in_sensor,
)
from kinlog.adapters.simulate.sim import SimResult, session_key, simulate, simulate_chunks

__all__ = [
    "FAULT_NAMES", "FaultConfig", "RigConfig", "SensorPlacement", "SimConfig", "SimResult", "SubjectConfig",
    "gross_outlier_mask", "session_key", "simulate", "simulate_chunks", "true_label_index", "truth_at",
    "truth_in_sensor",
]
