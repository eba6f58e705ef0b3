"""The fusion methods, by name: what batch fuse, streaming fuse, leave-one-out, the CLI's
``--method`` choices and the pipeline validation look a method up in.

A method is an object with the :class:`FusionMethod` protocol. The built-in ones
(:mod:`kinlog.stages.fuse.builtin`) are registered the first time the registry is asked;
a new one is one module that defines the object and calls :func:`register`::

    from kinlog.stages.fuse import registry
    from kinlog.stages.fuse.builtin.base import WeightedMethod

    class Median(WeightedMethod):
        ...

    registry.register("median", Median())

This module imports nothing of the fuse stage at import time, so the parameter classes (and a
CLI that lists the names) can use :func:`names` without an import cycle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

from kinlog.errors import ParameterError

if TYPE_CHECKING:  # types only: the fuse modules import this one
    import numpy as np

    from kinlog.joints import JointSet
    from kinlog.stages.fuse.core import Stacked
    from kinlog.stages.fuse.params import FuseParams
    from kinlog.stages.fuse.streaming import FusedFrame


class FrameFuser(Protocol):
    """One method's streaming state over one stream (what :class:`StreamingFuser` drives).

    Attributes:
        lag: frames between a pushed frame and the frame ``push`` returns (0 unless smoothed).
        n_floored: variance estimates raised to ``var_floor_m2`` so far (valid joint-frames).
        n_frames: frames pushed so far.
    """

    lag: int
    n_floored: int
    n_frames: int

    def push(self, x: np.ndarray, valid: np.ndarray, state: np.ndarray, t_ns: int | None) -> FusedFrame | None:
        """One frame: x float64 (s, j, 3) metres, reference frame; valid bool (s, j); state
        uint8 (s, j); t_ns the frame's time (ns) or None. Returns the fused frame ``lag``
        frames back (None while the first ``lag`` are in)."""
        ...

    def flush(self) -> list[FusedFrame]:
        """End of the stream: the frames still held back (oldest first)."""
        ...


@runtime_checkable
class FusionMethod(Protocol):
    """What a fusion method gives each of its users.

    Batch (``fuse``): :meth:`uses_consensus`, :meth:`estimate` (variances and raw weights,
    which ``methods.combine`` turns into the weighted mean), then :meth:`finish` (a smoother or
    a method whose result is not a weighted mean replaces the mean). Streaming: ``streaming``
    says whether there is a causal per-frame form and :meth:`stream` builds it. Leave-one-out:
    :meth:`leave_one_out` gives the parameters for the fusion without one sensor.

    Shapes (``f`` frames, ``s`` sensors, ``j`` joints): variances and weights (f, s, j), variances
    in m^2 (3-D: summed over axes), NaN where the method has none; fused (f, j, 3) metres.

    Time chunks (optional member, :func:`overlap`): ``overlap(p) -> (lead, trail) | None``, the
    frames before and after a chunk's own frames that a chunk is read with so that its frames come
    out as in a whole-session run (what a method accumulates from the session start it carries
    through ``Stacked.carry`` instead). A method without it, or returning None, is fused whole.
    """

    @property
    def streaming(self) -> bool:
        """Whether :meth:`stream` gives a per-frame form (False: batch only)."""
        ...

    def uses_consensus(self, p: FuseParams) -> bool:
        """Run the cross-view check before this method (``p.consensus``)."""
        ...

    def estimate(self, st: Stacked, valid: np.ndarray, p: FuseParams, centered: bool | None
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        """(variances (f, s, j), raw weights (f, s, j) >= 0, number of floored variances) from
        the stacked inputs with ``valid`` (after the cross-view check). ``centered`` overrides
        ``p.pairwise_variance.centered`` where the method has a window (None: the parameter's)."""
        ...

    def finish(self, st: Stacked, valid: np.ndarray, fused: np.ndarray, w: np.ndarray, n: np.ndarray,
               var: np.ndarray, p: FuseParams, centered: bool | None) -> tuple[np.ndarray, np.ndarray]:
        """(fused (f, j, 3), variances (f, s, j)) after the weighted mean ``fused`` with its
        renormalised weights ``w`` and sensor counts ``n``: the same arrays when nothing follows."""
        ...

    def stream(self, p: FuseParams, sensors: tuple[str, ...], n_joints: int, reference: str,
               joint_set: JointSet | None) -> FrameFuser:
        """The per-frame form (only called when ``streaming`` is true).

        Raises:
            ParameterError: parameters the stream cannot use (``single``'s sensor not streamed).
        """
        ...

    def leave_one_out(self, p: FuseParams, left_out: str, rest: tuple[str, ...], frame: str) -> FuseParams:
        """Parameters for fusing ``rest`` (every sensor but ``left_out``; ``frame`` = the
        aligned frame's name, the reference sensor)."""
        ...


_METHODS: dict[str, FusionMethod] = {}
_LOADED: set[str] = set()  # "builtin" once the built-ins are in


def _load_builtins() -> None:
    if _LOADED:
        return
    _LOADED.add("builtin")
    from kinlog.stages.fuse.builtin import BUILTIN

    builtin = dict(BUILTIN)
    for name, method in _METHODS.items():  # registered before the first look-up: after the built-ins
        builtin.setdefault(name, method)
    _METHODS.clear()
    _METHODS.update(builtin)


def register(name: str, method: FusionMethod, *, replace: bool = False) -> None:
    """Make ``method`` available as ``name`` (``[fuse] method = name``, ``--method name``).

    Raises:
        ParameterError: ``name`` is empty or taken (unless ``replace``), or ``method`` lacks
            part of :class:`FusionMethod`.
    """
    _load_builtins()
    if not isinstance(name, str) or not name.strip():
        raise ParameterError(f"fusion method name must be a non-empty string, got {name!r}")
    if not isinstance(method, FusionMethod):
        msg = f"fusion method {name!r}: {type(method).__name__} lacks part of the FusionMethod protocol"
        raise ParameterError(msg)
    if name in _METHODS and not replace:
        raise ParameterError(f"fusion method {name!r} is already registered")
    _METHODS[name] = method


def unregister(name: str) -> None:
    """Remove a registered method (tests and plug-ins that replace one); unknown: ParameterError."""
    get(name)
    del _METHODS[name]


def get(name: str) -> FusionMethod:
    """The method registered as ``name``.

    Raises:
        ParameterError: no such method; the message lists the registered names.
    """
    _load_builtins()
    try:
        return _METHODS[name]
    except (KeyError, TypeError):
        msg = f"fuse parameter method must be one of {', '.join(_METHODS)}; got {name!r}"
        raise ParameterError(msg) from None


def names() -> tuple[str, ...]:
    """The registered method names: the built-ins in their order, then others as registered."""
    _load_builtins()
    return tuple(_METHODS)


def streaming_names() -> tuple[str, ...]:
    """The registered methods that have a streaming form."""
    _load_builtins()
    return tuple(k for k, v in _METHODS.items() if v.streaming)


def overlap(name: str, p: FuseParams) -> tuple[int, int] | None:
    """(lead, trail) frames the method ``name`` needs around a time chunk, or None: the method
    does not declare its overlap and is fused over the whole session at once."""
    fn = getattr(get(name), "overlap", None)
    return fn(p) if callable(fn) else None
