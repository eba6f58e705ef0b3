"""Provenance: what made a file, from what, with which parameters (MCAP metadata records)."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import kinlog

PROVENANCE = "kinlog.provenance"  # metadata record name
SUMMARY = "kinlog.summary"  # metadata record name for a stage's summary (JSON values)
RAW_STAGES = frozenset({"simulate", "import", "capture", "merge", "recover"})


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes, read once per version of the file in this process
    (``kinlog.io.peek``: opening an MCAP file to check its CRCs computes it in the same pass)."""
    from kinlog.io.peek import file_key, known_sha256, remember_sha256

    key = file_key(path)
    known = known_sha256(key)
    if known is not None:
        return known
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    remember_sha256(key, h.hexdigest())
    return h.hexdigest()


@dataclass(frozen=True)
class Provenance:
    """The provenance record of one file.

    Attributes:
        stage: what wrote the file (``simulate``, ``import``, ``clean``, ``align``, ``fuse``, ...).
        session_id: one id per session, set by the adapter and carried by every later stage
            (also the rerun recording id).
        params: the stage's parameters, JSON-serialisable.
        pipeline: pipeline name (``paper``, ``default``) or ``""``.
        inputs: list of {"name", "path", "sha256", "stage"} for each input file.
        kinlog_version, python, command: environment of the run.
        resolved: what the stage chose from the data where a parameter left it open (align's
            ``reference = "auto"``: ``{"reference": "kinect3", "reference_rule": ...}``);
            ``params`` keep the values as given, so re-runs compare like with like.

    ``to_metadata(relative_to=folder)`` records the input paths and the command line's path
    arguments relative to the output's folder, so the same command on the same inputs gives
    the same bytes in any folder.
    """

    stage: str
    session_id: str
    params: dict[str, Any] = field(default_factory=dict)
    pipeline: str = ""
    inputs: tuple[dict[str, str], ...] = ()
    kinlog_version: str = kinlog.__version__
    python: str = field(default_factory=lambda: platform.python_version())
    command: str = field(
        default_factory=lambda: " ".join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv)))
    resolved: dict[str, Any] = field(default_factory=dict)

    @property
    def is_raw(self) -> bool:
        return self.stage in RAW_STAGES

    def to_metadata(self, relative_to: str | Path | None = None) -> dict[str, str]:
        inputs = list(self.inputs)
        command = self.command
        if relative_to is not None:
            inputs = [{**i, "path": relative_path(i["path"], relative_to)} if i.get("path") else i for i in inputs]
            command = " ".join(relative_path(a, relative_to) if _is_path(a) else a for a in command.split(" "))
        return {
            "stage": self.stage,
            "session_id": self.session_id,
            "pipeline": self.pipeline,
            "params": json.dumps(self.params, sort_keys=True, default=_jsonable),
            "inputs": json.dumps(inputs),
            "kinlog_version": self.kinlog_version,
            "python": self.python,
            "command": command,
        } | ({"resolved": json.dumps(self.resolved, sort_keys=True, default=_jsonable)} if self.resolved else {})

    @staticmethod
    def from_metadata(data: dict[str, str]) -> Provenance:
        return Provenance(
            stage=data.get("stage", ""),
            session_id=data.get("session_id", ""),
            params=json.loads(data.get("params", "{}")),
            pipeline=data.get("pipeline", ""),
            inputs=tuple(json.loads(data.get("inputs", "[]"))),
            kinlog_version=data.get("kinlog_version", ""),
            python=data.get("python", ""),
            command=data.get("command", ""),
            resolved=json.loads(data.get("resolved", "{}")),
        )


def input_record(path: str | Path, stage: str = "") -> dict[str, str]:
    """The provenance entry of one input file: its name, SHA-256 and the stage that wrote it."""
    p = Path(path)
    return {"name": p.name, "path": str(p), "sha256": sha256_file(p), "stage": stage}


def new_session_id(seed: str | None = None) -> str:
    """A session id: deterministic from ``seed`` (so the simulator is reproducible), else random
    (only a live capture, whose data does not exist yet, has no seed)."""
    if seed is None:
        return str(uuid.uuid4())
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"kinlog:{seed}"))


def session_id_of(prov: Provenance | None, path: str | Path) -> str:
    """The session a file belongs to: its provenance's id, else one derived from the file's
    content (a recording another tool wrote, or whose provenance is damaged), so every stage
    run on the same file agrees on it."""
    if prov is not None and prov.session_id:
        return prov.session_id
    return new_session_id(f"content:{sha256_file(path)}")


def relative_path(path: str | Path, base: str | Path) -> str:
    """``path`` relative to the folder ``base`` (POSIX separators), for recording in a file."""
    try:
        rel = os.path.relpath(Path(path).resolve(), Path(base).resolve())
    except ValueError:  # another drive (Windows): keep the name only
        rel = Path(path).name
    return Path(rel).as_posix()


def _is_path(arg: str) -> bool:
    """Whether a command-line argument names an existing file or folder (not an option)."""
    return bool(arg) and not arg.startswith("-") and os.path.exists(arg)


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__dataclass_fields__"):
        from dataclasses import asdict

        return asdict(obj)
    return str(obj)
