"""The per-sensor clean checks, by name, run in a declared order (steps 2-6 of
:mod:`kinlog.stages.clean`).

A check is a function ``check(series, params) -> None`` (:class:`Check`) that reads one
sensor's :class:`Series` and marks the samples it rejects with :meth:`Series.reject` (the first
reason wins: a check only judges samples still OK), or corrects them in place (the leg swap).
Each reads its own switch from ``CleanParams`` and returns at once when off. The batched
K-means and the paper's rules (step 7) and the confirmation and Table I rule (steps 8-9) run
over all sensors after these and are not checks.

The built-in order: ``tracking``, ``leg_swap``, ``region``, ``velocity``, ``structure``,
``lateral``, ``twin``, ``bone``, ``phase``. :func:`register` adds one (at the end, or before or
after a named one).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kinlog.errors import ParameterError
from kinlog.joints import JointSet
from kinlog.stages.clean.arrays import rep3
from kinlog.stages.clean.body_checks import bone_rejects, lateral_rejects, tracking_rejects, twin_rejects
from kinlog.stages.clean.legswap import apply_leg_swap, leg_swap_frames
from kinlog.stages.clean.params import CleanParams
from kinlog.stages.clean.phase import phase_rejects
from kinlog.stages.clean.region import region_outside, structure_violations
from kinlog.stages.clean.subject import Subject
from kinlog.stages.clean.temporal import temporal_reference, velocity_spikes
from kinlog.types import Correction, RawBodies, Reason


@dataclass
class Series:
    """One sensor's subject series while the checks judge it (sensor frame, metres).

    Attributes:
        raw: the sensor's RawBodies; subject: the chosen body.
        raw_pos: float64 (n_frames, n_joints, 3) as reported (before the leg relabelling).
        pos: float64 (n_frames, n_joints, 3), NaN where not reported; relabelled by ``leg_swap``.
        state: uint8 (n_frames, n_joints) TrackingState; reason: uint8 (n_frames, n_joints)
            Reason (OK until a check rejects the sample); reported: bool (n_frames, n_joints).
        correction: uint8 (n_frames,) Correction flags.
        lat: float64 (n_frames, 3), the body's lateral axis (``region.lateral_axis``).
        warnings: what the summary will list; leg_swap_frames: frames relabelled.
        phase_resid: float64 (n_frames, n_joints) metres from the ``phase`` check (None if off);
        phase_info: its counts (``mirror_samples``, ``mirror_calls``).
    """

    raw: RawBodies
    subject: Subject
    raw_pos: np.ndarray
    pos: np.ndarray
    state: np.ndarray
    reason: np.ndarray
    reported: np.ndarray
    correction: np.ndarray
    lat: np.ndarray
    warnings: list[str]
    leg_swap_frames: int = 0
    phase_resid: np.ndarray | None = None
    phase_info: dict[str, int] = field(default_factory=dict)

    @property
    def js(self) -> JointSet:
        return self.raw.joint_set

    @property
    def t_ns(self) -> np.ndarray:
        return self.raw.t_ns

    @property
    def ok(self) -> np.ndarray:
        """bool (n_frames, n_joints): samples no check has rejected (and reported)."""
        return self.reason == Reason.OK

    def reject(self, mask: np.ndarray, code: Reason) -> None:
        """Set ``code`` where ``mask`` and the sample is still OK (first reason wins)."""
        self.reason[mask & (self.reason == Reason.OK)] = code


Check = Callable[[Series, CleanParams], None]


def tracking(s: Series, params: CleanParams) -> None:
    """NOT_TRACKED positions (and INFERRED ones, by mode) -> TRACKING_STATE (``evidence``: the
    INFERRED part waits for the temporal reference of ``velocity``)."""
    if not params.tracking.enabled:
        return
    tp = params.tracking
    if tp.inferred == "evidence":
        tp = dataclasses.replace(tp, inferred="ignore")
    s.reject(tracking_rejects(s.state, s.ok, tp), Reason.TRACKING_STATE)


def leg_swap(s: Series, params: CleanParams) -> None:
    """Relabel the legs of swapped frames (positions, state, reasons), ``Correction.LEG_SWAP``."""
    if not (params.leg_swap.enabled and s.raw.n_frames):
        return
    js = s.js
    swapped, _score = leg_swap_frames(s.pos, s.reported, js, params.leg_swap, s.lat)
    if swapped.any():
        s.pos, s.state = apply_leg_swap(s.pos, s.state, swapped, js)
        s.reason[swapped] = s.reason[swapped][:, js.leg_mirror]
        s.reported[swapped] = s.reported[swapped][:, js.leg_mirror]
        s.correction[swapped] |= np.uint8(Correction.LEG_SWAP)
        s.leg_swap_frames = int(swapped.sum())


def region(s: Series, params: CleanParams) -> None:
    """The paper's spatial region (step 2) -> REGION."""
    if params.region.enabled:
        s.reject(region_outside(s.pos, s.js, params.region, s.subject.centre), Reason.REGION)


def velocity(s: Series, params: CleanParams) -> None:
    """Velocity spikes against the temporal reference -> VELOCITY; with ``tracking.inferred =
    "evidence"`` also the INFERRED samples off it -> TRACKING_STATE (both judge the samples
    accepted before either)."""
    evidence = params.tracking.enabled and params.tracking.inferred == "evidence"
    if not (params.velocity.enabled or evidence):
        return
    ok = s.ok
    resid, gap = temporal_reference(s.pos, ok, s.t_ns, params.velocity.window)
    if evidence:
        ev = dataclasses.replace(params.tracking, not_tracked=False)
        s.reject(tracking_rejects(s.state, ok, ev, resid), Reason.TRACKING_STATE)
    if params.velocity.enabled:
        s.reject(velocity_spikes(s.pos, ok, s.t_ns, params.velocity, resid, gap), Reason.VELOCITY)


def _structure_on(params: CleanParams) -> bool:
    return params.region.enabled and params.region.structure


def structure(s: Series, params: CleanParams) -> None:
    """Body structure (joints on the wrong side of their parents) -> STRUCTURE."""
    if not _structure_on(params):
        return
    ok_pos = np.where(rep3(s.ok), s.pos, np.nan)
    s.reject(structure_violations(ok_pos, s.js, params.region.structure_margin_m, s.lat), Reason.STRUCTURE)


def lateral(s: Series, params: CleanParams) -> None:
    """Left/right joints on the wrong side of the lateral axis -> STRUCTURE."""
    if _structure_on(params) and params.region.lateral_tol_m > 0:
        s.reject(lateral_rejects(s.pos, s.ok, s.state, s.js, params.region.lateral_tol_m, s.lat), Reason.STRUCTURE)


def twin(s: Series, params: CleanParams) -> None:
    """A joint on top of its left/right twin -> STRUCTURE."""
    if _structure_on(params) and params.region.superposition_m > 0:
        s.reject(twin_rejects(s.pos, s.ok, s.state, s.js, params.region.superposition_m), Reason.STRUCTURE)


def bone(s: Series, params: CleanParams) -> None:
    """Bone lengths inconsistent with the session's -> BONE_LENGTH."""
    if params.bone.enabled:
        rej, _med = bone_rejects(s.pos, s.ok, s.js, params.bone)
        s.reject(rej, Reason.BONE_LENGTH)


def phase(s: Series, params: CleanParams) -> None:
    """The gait-phase template -> PHASE; keeps every sample's residual (``phase_resid``)."""
    if params.phase.enabled and s.raw.n_frames:
        rej, s.phase_resid = phase_rejects(s.pos, s.ok, s.state, s.t_ns, s.js, params.phase, s.phase_info)
        s.reject(rej, Reason.PHASE)


_CHECKS: dict[str, Check] = {
    "tracking": tracking, "leg_swap": leg_swap, "region": region, "velocity": velocity,
    "structure": structure, "lateral": lateral, "twin": twin, "bone": bone, "phase": phase,
}


def register(name: str, check: Check, *, before: str | None = None, after: str | None = None) -> None:
    """Add ``check`` as ``name``: at the end of the order, or just before/after a named check.

    Raises:
        ParameterError: the name is taken or empty, both ``before`` and ``after`` given, or
            either names no check.
    """
    if not isinstance(name, str) or not name.strip() or name in _CHECKS:
        raise ParameterError(f"clean check name {name!r} is empty or already registered")
    if not callable(check):
        raise ParameterError(f"clean check {name!r} must be callable as check(series, params)")
    if before is not None and after is not None:
        raise ParameterError(f"clean check {name!r}: give before or after, not both")
    items = list(_CHECKS.items())
    at = len(items)
    anchor = before if before is not None else after
    if anchor is not None:
        get(anchor)
        at = [k for k, _ in items].index(anchor) + (0 if before is not None else 1)
    items.insert(at, (name, check))
    _CHECKS.clear()
    _CHECKS.update(items)


def unregister(name: str) -> None:
    """Remove a check (ParameterError when there is none of that name)."""
    get(name)
    del _CHECKS[name]


def get(name: str) -> Check:
    """The check registered as ``name``; ParameterError listing the names otherwise."""
    try:
        return _CHECKS[name]
    except KeyError:
        raise ParameterError(f"no clean check {name!r} (registered: {', '.join(_CHECKS)})") from None


def names() -> tuple[str, ...]:
    """The registered checks in the order they run."""
    return tuple(_CHECKS)


def run_checks(s: Series, params: CleanParams) -> None:
    """Every registered check on ``s``, in order (in place)."""
    for check in tuple(_CHECKS.values()):
        check(s, params)
