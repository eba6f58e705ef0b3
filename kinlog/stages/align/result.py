"""What align returns: the aligned sensors, their calibrations and a JSON-able summary (the
last step of :func:`kinlog.stages.align.align_session`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinlog.stages.align.reference import ReferenceChoice
from kinlog.stages.align.resample import dropped_frames, nominal_period_ns
from kinlog.stages.align.rigid import RigidFit
from kinlog.stages.align.timesync import ClockFit
from kinlog.stages.align.transforms import suspect_fits
from kinlog.types import Calibration, Correction, Reason, RigidTransform, Skeletons


@dataclass(frozen=True, eq=False)
class AlignResult:
    """What align produced.

    Attributes:
        aligned: sensor -> Skeletons in the reference frame on the reference timeline
            (``t_ns`` = the reference's ``t_ns``, ``frame`` = reference name).
        calibrations: sensor -> Calibration (the reference gets identity).
        reference: the reference sensor's name.
        summary: JSON-able figures per sensor and totals.
        clocks: sensor -> ClockFit.
        residual_rms_m: sensor -> float64 (n_ref_frames,), per-frame RMS distance to the
            reference over joints valid in both (NaN where none).
        leg_swaps: sensor -> bool (n_clean_frames,), the sensor's own frames align relabelled.
        mirror_scores: sensor -> absolute mirror score of the input labels (< 0: mirrored).
        native_t_ns: sensor -> int64 (n_clean_frames,), the input host timestamps (index of
            ``leg_swaps``).
    """

    aligned: dict[str, Skeletons]
    calibrations: dict[str, Calibration]
    reference: str
    summary: dict[str, Any]
    clocks: dict[str, ClockFit] = field(default_factory=dict)
    residual_rms_m: dict[str, np.ndarray] = field(default_factory=dict)
    leg_swaps: dict[str, np.ndarray] = field(default_factory=dict)
    mirror_scores: dict[str, float] = field(default_factory=dict)
    native_t_ns: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Decisions:
    """What the steps of align decided, sensor -> value (every sensor, the reference too).

    Attributes:
        scores: absolute mirror score of the input labels (< 0: mirrored; NaN: unknown).
        mirrored: the sensor's labels were mirrored (relabelled with ``js.mirror``).
        relation: the relative mirror check against the reference (``"same"``, ``"flipped"``,
            ``"unknown"``; sensors not checked are missing).
        clocks: host clock -> reference clock.
        transforms: own frame -> reference frame.
        fits: the rigid fits estimated here (sensors with a given transform are missing).
        methods: how each transform was found (``"identity"``, ``"tls-irls-..."``, ``"file:..."``).
        leg_swaps: bool (n_clean_frames,), the sensor's own frames align relabelled.
    """

    scores: dict[str, float]
    mirrored: dict[str, bool]
    relation: dict[str, str]
    clocks: dict[str, ClockFit]
    transforms: dict[str, RigidTransform]
    fits: dict[str, RigidFit]
    methods: dict[str, str]
    leg_swaps: dict[str, np.ndarray]


def residuals(a: Skeletons, refa: Skeletons) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances of a sensor's aligned joints to the reference's (both in the reference frame
    on the reference timeline), over the joint-frames valid in both: (RMS per joint float64
    (n_joints,), m, NaN where never both; RMS per frame float64 (n_frames,), m, NaN where
    none; the joint-frames used, bool (n_frames, n_joints))."""
    ok = a.valid & refa.valid
    d = np.linalg.norm(a.positions - refa.positions, axis=2)
    d = np.where(ok, d, np.nan)
    with np.errstate(all="ignore"):
        n_j = ok.sum(axis=0)
        rms_j = np.sqrt(np.nansum(d * d, axis=0) / np.maximum(n_j, 1))
        rms_j[n_j == 0] = np.nan
        n_f = ok.sum(axis=1)
        per_frame = np.where(n_f > 0, np.sqrt(np.nansum(d * d, axis=1) / np.maximum(n_f, 1)), np.nan)
    return rms_j, per_frame, ok


def _calibration(s: str, ref: str, dec: Decisions, rms_j: np.ndarray, n_ok: int, n_drop: int) -> Calibration:
    """Sensor ``s``'s Calibration (transform, clock, mirroring and the fit's figures in ``extra``);
    rms_j: its per-joint residual RMS (m); n_ok: joint-frames valid in it and the reference."""
    c = dec.clocks[s]
    fit = dec.fits.get(s)
    extra = {
        "clock_t0_ns": float(c.t0_ns), "clock_drift_std": float(c.drift_std),
        "clock_peak_corr": float(c.peak_corr), "clock_peak_margin": float(c.peak_margin),
        "mirror_score": float(dec.scores[s]), "dropped_frames": float(n_drop),
        "leg_swaps": float(dec.leg_swaps[s].sum()),
    }
    if fit is not None:
        extra.update({"rotation_std_deg": fit.rotation_std_deg, "sigma_m": fit.sigma_m,
                      "posterior_rotation_std_deg": fit.posterior_rotation_std_deg,
                      "position_std_m": fit.position_std_m,
                      "motion_rms_m": float(fit.motion_m[0]),
                      "n_inliers": float(fit.n_inliers), "irls_iterations": float(fit.iterations)})
    return Calibration(
        sensor=s, reference=ref, transform=dec.transforms[s],
        rms_residual_m=rms_j if s != ref else np.zeros(rms_j.size), method=dec.methods[s],
        clock_offset_ns=int(c.offset_ns), clock_drift=float(c.drift), clock_offset_std_ns=float(c.offset_std_ns),
        mirrored=bool(dec.mirrored[s]), n_pairs=int(fit.n_pairs) if fit is not None else n_ok,
        extra=extra,
    )


@dataclass
class Tally:
    """A sensor's counts for the summary, summed over the chunks of a session (or taken over the
    whole session at once): input frames, the frames clean had relabelled (legs), the aligned
    frames interpolated, the joint-frames missing for a gap and those valid, and the per-frame
    residual RMS (m) as its sum of squares over the frames that have one and their number; with
    ``joints`` also the per-joint squared distances to the reference (m^2) and their counts."""

    frames_in: int = 0
    leg_swaps_clean: int = 0
    interpolated_frames: int = 0
    gap_joint_frames: int = 0
    valid_joint_frames: int = 0
    resid_sq: float = 0.0
    resid_n: int = 0
    joint_sq: np.ndarray | None = None
    joint_n: np.ndarray | None = None

    def add(self, clean: Skeletons, a: Skeletons, resid: np.ndarray) -> None:
        """Count a sensor's clean frames, its aligned frames and their per-frame residual RMS (m)."""
        self.frames_in += int(clean.n_frames)
        self.leg_swaps_clean += int(((clean.correction & Correction.LEG_SWAP) != 0).sum())
        self.interpolated_frames += int(((a.correction & Correction.INTERPOLATED) != 0).sum())
        self.gap_joint_frames += int((a.reason == Reason.GAP).sum())
        self.valid_joint_frames += int(a.valid.sum())
        self.resid_sq += float(np.nansum(resid ** 2))
        self.resid_n += int(np.isfinite(resid).sum())

    def add_joints(self, a: Skeletons, refa: Skeletons) -> None:
        """Sum the per-joint squared distances of the aligned sensor to the reference."""
        ok = a.valid & refa.valid
        d2 = np.where(ok, ((a.positions - refa.positions) ** 2).sum(axis=2), 0.0)
        jsq, jn = d2.sum(axis=0), ok.sum(axis=0)
        self.joint_sq = jsq if self.joint_sq is None else self.joint_sq + jsq
        self.joint_n = jn if self.joint_n is None else self.joint_n + jn

    def rms_joints(self) -> tuple[np.ndarray, int]:
        """(RMS distance per joint float64 (n_joints,), m, NaN where never both valid; the
        joint-frames valid in both)."""
        assert self.joint_sq is not None and self.joint_n is not None
        with np.errstate(all="ignore"):
            rms = np.sqrt(self.joint_sq / np.maximum(self.joint_n, 1))
        rms[self.joint_n == 0] = np.nan
        return rms, int(self.joint_n.sum())

    def rms_mm(self) -> float:
        """RMS over frames of the per-frame residual RMS, mm (NaN when no frame has one)."""
        with np.errstate(all="ignore"):
            return float(np.sqrt(np.float64(self.resid_sq) / self.resid_n)) * 1e3 if self.resid_n else float("nan")


def _sensor_summary(s: str, ref: str, dec: Decisions, tally: Tally, cal: Calibration, period: float,
                    n_drop: int) -> dict[str, Any]:
    """The summary's entry for sensor ``s``: tally = its counts (input, aligned, residuals),
    period = its nominal frame period (ns)."""
    c = dec.clocks[s]
    fit = dec.fits.get(s)
    return {
        "method": dec.methods[s], "mirrored": bool(dec.mirrored[s]), "mirror_score": _num(dec.scores[s]),
        "mirror_relation": dec.relation.get(s, "reference" if s == ref else "unchecked"),
        "clock_offset_ms": c.offset_ns / 1e6, "clock_drift_ppm": c.drift * 1e6,
        "clock_offset_std_ms": _num(c.offset_std_ns / 1e6), "clock_peak_corr": _num(c.peak_corr),
        "clock_peak_margin": _num(c.peak_margin), "clock_method": c.method,
        "nominal_rate_hz": _num(1e9 / period) if np.isfinite(period) else None,
        "frames_in": tally.frames_in, "dropped_frames": n_drop,
        "leg_swaps_clean": tally.leg_swaps_clean,
        "leg_swaps_align": int(dec.leg_swaps[s].sum()),
        "interpolated_frames": tally.interpolated_frames,
        "gap_joint_frames": tally.gap_joint_frames,
        "valid_joint_frames": tally.valid_joint_frames,
        "n_pairs": cal.n_pairs,
        "rms_residual_mm": _num(tally.rms_mm()) if s != ref else 0.0,
        "rotation_std_deg": _num(fit.posterior_rotation_std_deg) if fit is not None else None,
        "position_std_cm": _num(fit.position_std_m * 100) if fit is not None else None,
    }


def assemble(clean: dict[str, Skeletons], aligned: dict[str, Skeletons], sensors: list[str],
             choice: ReferenceChoice, max_gap_s: float, dec: Decisions) -> AlignResult:
    """The AlignResult of the aligned sensors (reference frame, reference timeline; sensors:
    the reference first) and the decisions: residuals, calibrations and the summary (with the
    fits whose residual scale is far above the others' flagged ``suspect_fit``)."""
    ref = sensors[0]
    resid: dict[str, np.ndarray] = {}
    tallies: dict[str, Tally] = {}
    rms: dict[str, tuple[np.ndarray, int]] = {}
    for s in sensors:
        rms_j, resid[s], ok = residuals(aligned[s], aligned[ref])
        rms[s] = rms_j, int(ok.sum())
        tallies[s] = Tally()
        tallies[s].add(clean[s], aligned[s], resid[s])
    calibs, summary = summarize(sensors, {s: clean[s].t_ns for s in sensors}, tallies, rms, choice, max_gap_s, dec)
    return AlignResult(aligned=aligned, calibrations=calibs, reference=ref, summary=summary, clocks=dec.clocks,
                       residual_rms_m=resid, leg_swaps=dec.leg_swaps, mirror_scores=dec.scores,
                       native_t_ns={s: clean[s].t_ns for s in sensors})


def summarize(sensors: list[str], native_t_ns: dict[str, np.ndarray], tallies: dict[str, Tally],
              rms: dict[str, tuple[np.ndarray, int]], choice: ReferenceChoice, max_gap_s: float, dec: Decisions,
              ) -> tuple[dict[str, Calibration], dict[str, Any]]:
    """The calibrations and the JSON-able summary of a session from each sensor's input
    timestamps (int64 ns), its tally, its per-joint residual RMS (m) with the joint-frames
    behind it, and the decisions (sensors: the reference first)."""
    ref = sensors[0]
    calibs: dict[str, Calibration] = {}
    summ: dict[str, Any] = {}
    for s in sensors:
        period = nominal_period_ns(native_t_ns[s])
        n_drop = dropped_frames(native_t_ns[s], period)
        calibs[s] = _calibration(s, ref, dec, rms[s][0], rms[s][1], n_drop)
        summ[s] = _sensor_summary(s, ref, dec, tallies[s], calibs[s], period, n_drop)
    suspects = suspect_fits(dec.fits)
    for s in summ:
        summ[s]["suspect_fit"] = s in suspects
    summary = {
        "reference": ref, "reference_choice": choice.to_json(), "sensors": summ, "suspect_fits": sorted(suspects),
        "corrections": {
            "mirrored_sensors": [s for s in sensors if dec.mirrored[s]],
            "leg_swaps_align": int(sum(int(v.sum()) for v in dec.leg_swaps.values())),
            "leg_swaps_clean": int(sum(summ[s]["leg_swaps_clean"] for s in sensors)),
        },
        "max_gap_s": max_gap_s,
    }
    return calibs, summary


def _num(v: float) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None
