"""What a writer hands to the decoded-series cache: the series it wrote, as a reader decodes them.

``McapOut`` collects a copy of every series its typed writers get (``write_skeletons``,
``write_fused``, ``write_weights``; several calls per topic when a stage writes chunk by
chunk) and, once the file is renamed into place, stores under the new file's key what
``read_skeletons``/``read_fused``/``read_weights`` would decode from it: the same dtypes, the
frames in log-time order, the fields a reader fills in (the fused series' reason and state).
A series the reader would refuse (implausible positions, an unknown joint set) or whose
pieces do not fit together is not handed over; the next reader then reads the file.
Series whose round trip through the wire format is not exact (calibrations and truth poses
go through quaternions) are never handed over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.errors import KinlogError
from kinlog.io import codec
from kinlog.io.cache import CACHE, nbytes
from kinlog.types import FusionWeights, Skeletons

_SKELETON_DTYPES = {"t_ns": np.int64, "positions": np.float64, "valid": np.bool_, "reason": np.uint8,
                    "state": np.uint8, "correction": np.uint8, "body_id": np.uint64}


@dataclass
class Handoff:
    """The pieces of each topic written so far (copies), at most ``budget`` bytes in all; past it
    (a long session, whose readers read time windows) nothing is kept; outside a run
    (``kinlog.io.cache.active``) the budget is 0."""

    budget: int = field(default_factory=lambda: CACHE.limit // 2 if CACHE.enabled else 0)
    pieces: dict[str, list[tuple[str, Any]]] = field(default_factory=dict)
    refused: set[str] = field(default_factory=set)
    size: int = 0

    def add(self, topic: str, kind: str, value: Any) -> None:
        """Keep a copy of one piece (``kind``: skeletons, fused, weights) written on ``topic``."""
        if self.budget <= 0 or topic in self.refused:
            return
        copied = _copy(value)
        size = nbytes(copied)
        self.size += size
        if self.size > self.budget:
            self.budget, self.pieces = 0, {}
            return
        parts = self.pieces.setdefault(topic, [])
        parts.append((kind, copied))
        if sum(nbytes(v) for _, v in parts) > CACHE.entry_limit:  # the cache would not keep it
            self.size -= sum(nbytes(v) for _, v in parts)
            self.refuse(topic)

    def refuse(self, topic: str) -> None:
        """``topic`` was also written some other way: its pieces are not the whole channel."""
        self.refused.add(topic)
        self.pieces.pop(topic, None)

    def commit(self, path: Path) -> None:
        """Store what a reader would decode from ``path`` (just renamed into place)."""
        if not self.pieces:
            return
        from kinlog.io.integrity import file_key

        key = file_key(path)
        CACHE.forget(key[0])
        for topic, parts in self.pieces.items():
            try:
                value = _assemble(path, topic, parts)
            except (KinlogError, ValueError):  # what a reader would refuse, or pieces that do not fit
                value = None
            if value is not None:
                CACHE.put(key, topic, value)
        self.pieces = {}


def _copy(value: Any) -> Any:
    if isinstance(value, Skeletons):
        return Skeletons(**{f: (np.array(getattr(value, f), dtype=_SKELETON_DTYPES[f]) if f in _SKELETON_DTYPES
                                else getattr(value, f)) for f in value.__dataclass_fields__})
    if isinstance(value, FusionWeights):
        return FusionWeights(tuple(value.sensors), np.array(value.t_ns, dtype=np.int64),
                             np.array(value.weights, dtype=np.float64), np.array(value.variances, dtype=np.float64))
    sk, method, ns = value
    return _copy(sk), str(method), np.array(ns, dtype=np.uint8)


def _assemble(path: Path, topic: str, parts: list[tuple[str, Any]]) -> Any:
    kinds = {k for k, _ in parts}
    if len(kinds) != 1:
        return None
    kind = kinds.pop()
    values = [v for _, v in parts]
    if kind == "skeletons":
        return _skeletons(path, topic, values)
    if kind == "fused":
        return _fused(path, values)
    return _weights(values)


def _cat(items: list[Any], name: str) -> np.ndarray:
    return np.concatenate([getattr(x, name) for x in items]) if len(items) > 1 else getattr(items[0], name)


def _order(t: np.ndarray) -> np.ndarray | None:
    """The stable log-time order a reader puts frames in (None: already in order); log times
    are unsigned, so a negative time cannot be handed over (ValueError)."""
    if t.size and t.min() < 0:
        raise ValueError("negative log time")
    return np.argsort(t, kind="stable") if t.size > 1 and (np.diff(t) < 0).any() else None


def _skeletons(path: Path, topic: str, parts: list[Skeletons]) -> Skeletons | None:
    from kinlog.io.reader import check_plausible
    from kinlog.joints import joint_set

    first = parts[0]
    if any((p.sensor, p.frame, p.joint_set.name) != (first.sensor, first.frame, first.joint_set.name)
           for p in parts):
        return None
    js = joint_set(first.joint_set.name)
    fields = {f: _cat(parts, f) for f in _SKELETON_DTYPES}
    if fields["t_ns"].size == 0 or fields["positions"].shape[1:] != (len(js), 3):
        return None
    order = _order(fields["t_ns"])
    if order is not None:
        fields = {f: a[order] for f, a in fields.items()}
    sensor = codec.topic_kind(topic)[1]
    sk = Skeletons(sensor=sensor, frame=first.frame, joint_set=js, **fields)
    check_plausible(path, topic, sk.t_ns, sk.positions, sk.valid)
    return sk


def _fused(path: Path, parts: list[tuple[Skeletons, str, np.ndarray]]) -> tuple[Skeletons, str, np.ndarray] | None:
    methods = {m for _, m, _ in parts}
    sk = _skeletons(path, codec.FUSED_TOPIC, [p[0] for p in parts])
    if sk is None or len(methods) != 1:
        return None
    ns = np.concatenate([p[2] for p in parts]) if len(parts) > 1 else parts[0][2]
    if ns.shape != sk.valid.shape:
        return None
    order = _order(np.concatenate([p[0].t_ns for p in parts]))
    if order is not None:
        ns = ns[order]
    n, valid = sk.n_frames, sk.valid
    out = Skeletons(sensor="fused", t_ns=sk.t_ns, positions=sk.positions, valid=valid,
                    reason=np.where(valid, 0, 1).astype(np.uint8), state=np.where(valid, 2, 0).astype(np.uint8),
                    correction=np.zeros(n, dtype=np.uint8), body_id=np.zeros(n, dtype=np.uint64), frame=sk.frame,
                    joint_set=sk.joint_set)
    return out, methods.pop(), ns


def _weights(parts: list[FusionWeights]) -> FusionWeights | None:
    first = parts[0]
    if any(p.sensors != first.sensors for p in parts) or not first.sensors:
        return None
    t, w, v = _cat(parts, "t_ns"), _cat(parts, "weights"), _cat(parts, "variances")
    if t.size == 0 or w.ndim != 3 or w.shape[1] != len(first.sensors) or v.shape != w.shape:
        return None
    order = _order(t)
    if order is not None:
        t, w, v = t[order], w[order], v[order]
    return FusionWeights(sensors=first.sensors, t_ns=t, weights=w, variances=v)
