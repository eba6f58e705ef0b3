"""The importers, by name: what ``kinlog import <name>`` offers (``kinlog.cli.importers``
generates one subcommand per registered importer) and what the fuzz targets call.

An importer is an object with the :class:`Importer` protocol; :class:`ImportFormat` is the
plain one the built-ins use. Its ``run`` imports its task lazily, so loading the CLI imports no
task, adapter or MCAP module. A new format is one :func:`register` call::

    register(ImportFormat("openpose", "OpenPose JSON folders.", run_openpose, "a folder", ...))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

from kinlog.errors import ParameterError

RAW_OUTPUT = "the raw.mcap to write (SESSION/raw.mcap)"
REFERENCE_OUTPUT = "SESSION/reference.mcap, or an existing session folder"


@dataclass(frozen=True)
class ImportOption:
    """One option of an importer beyond its files and output.

    Attributes:
        name: the keyword ``run`` takes (``skip_bad_frames``); flag: the CLI's (``--skip-bad-frames``).
        type: ``bool`` (a flag), ``str`` or ``Path``; default: its value when not given (None: none).
    """

    name: str
    flag: str
    type: type
    default: Any
    help: str


@runtime_checkable
class Importer(Protocol):
    """A source format that becomes a session's ``raw.mcap`` (``kind = "raw"``) or a
    ``/reference`` recording (``kind = "reference"``).

    Attributes:
        name: the subcommand (``ntu``); help: its description; files_help: the file argument's;
        many: takes several files (one session's); output_help: the ``-o`` option's;
        options: the further options, as ``run`` keywords.
    """

    @property
    def name(self) -> str: ...

    @property
    def help(self) -> str: ...

    @property
    def files_help(self) -> str: ...

    @property
    def many(self) -> bool: ...

    @property
    def output_help(self) -> str: ...

    @property
    def options(self) -> tuple[ImportOption, ...]: ...

    @property
    def kind(self) -> Literal["raw", "reference"]: ...

    def run(self, files: Sequence[Path], output: Path, **options: Any) -> dict[str, Any]:
        """Import ``files`` into ``output``; returns the summary (``{"import": ...}`` for raw,
        the reference summary with ``output`` for reference). Raises KinlogError subclasses."""
        ...


@dataclass(frozen=True)
class ImportFormat:
    """An :class:`Importer` from its parts; ``call(files, output, **options)`` does the work."""

    name: str
    help: str
    call: Callable[..., dict[str, Any]]
    files_help: str
    many: bool = False
    output_help: str = RAW_OUTPUT
    options: tuple[ImportOption, ...] = ()
    kind: Literal["raw", "reference"] = "raw"

    def run(self, files: Sequence[Path], output: Path, **options: Any) -> dict[str, Any]:
        files = list(files)
        if not self.many and len(files) != 1:
            raise ParameterError(f"import {self.name}: one file expected, got {len(files)}")
        return self.call(files, output, **options)


def _ntu(files: list[Path], output: Path, *, skip_bad_frames: bool = False) -> dict[str, Any]:
    from kinlog.tasks.importers import import_ntu

    return import_ntu(files, output, skip_bad_frames=skip_bad_frames)


def _azure_json(files: list[Path], output: Path, *, sensor: str = "kinect1",
                skip_bad_frames: bool = False) -> dict[str, Any]:
    from kinlog.tasks.importers import import_azure_json

    return import_azure_json(files[0], output, sensor=sensor, skip_bad_frames=skip_bad_frames)


def _csv(files: list[Path], output: Path, *, joint_set: str | None = None,
         skip_bad_frames: bool = False) -> dict[str, Any]:
    from kinlog.tasks.importers import import_csv

    return import_csv(files[0], output, joint_set=joint_set, skip_bad_frames=skip_bad_frames)


def _trc(files: list[Path], output: Path, *, marker_map: Path | None = None) -> dict[str, Any]:
    from kinlog.tasks.importers import import_reference

    return import_reference(files[0], output, fmt="trc", marker_map=marker_map)


def _c3d(files: list[Path], output: Path, *, marker_map: Path | None = None) -> dict[str, Any]:
    from kinlog.tasks.importers import import_reference

    return import_reference(files[0], output, fmt="c3d", marker_map=marker_map)


_SKIP = ImportOption("skip_bad_frames", "--skip-bad-frames", bool, False,
                     "leave malformed frames out (counted, reported) instead of failing")
_MAP = ImportOption("marker_map", "--marker-map", Path, None,
                    "TOML marker -> joint map (default: kinlog's, for joint-centre, Plug-in Gait and "
                    "OpenPose names; see kinlog/data/marker_map.toml)")

BUILTIN: tuple[ImportFormat, ...] = (
    ImportFormat("ntu", "NTU RGB+D .skeleton files (Kinect v2); the cameras of one performance become one "
                 "session (C001 -> kinect1, ...). Timestamps are synthesised at 30 Hz (the format has none).",
                 _ntu, "SsssCcccPpppRrrrAaaa.skeleton files of one performance", many=True, options=(_SKIP,)),
    ImportFormat("azure-json", "Azure Kinect Body Tracking offline-processor JSON (32 joints, mm -> m).",
                 _azure_json, "JSON written by the Azure Kinect offline_processor",
                 options=(ImportOption("sensor", "--sensor", str, "kinect1", "sensor name of this camera"), _SKIP)),
    ImportFormat("csv", "kinlog's long CSV format (docs/sources.md).", _csv,
                 "long CSV: time_ns,sensor,body,joint,x,y,z,state",
                 options=(ImportOption("joint_set", "--joint-set", str, None,
                                       "kinect_v2 or azure_kinect (default: the file's '# joint_set=' comment, "
                                       "else inferred from the names)"), _SKIP)),
    ImportFormat("trc", "Motion capture as ground truth: a TRC file into a /reference channel.", _trc,
                 "a TRC marker file (OpenSim, Pose2Sim, Vicon/Qualisys export)", output_help=REFERENCE_OUTPUT,
                 options=(_MAP,), kind="reference"),
    ImportFormat("c3d", "Motion capture as ground truth: a C3D file's points into a /reference channel.", _c3d,
                 "a C3D file (Vicon, Qualisys, OptiTrack, ...)", output_help=REFERENCE_OUTPUT,
                 options=(_MAP,), kind="reference"),
)

_IMPORTERS: dict[str, Importer] = {f.name: f for f in BUILTIN}


def register(importer: Importer, *, replace: bool = False) -> None:
    """Make ``importer`` available as ``kinlog import <importer.name>``.

    Raises:
        ParameterError: the name is taken (unless ``replace``) or the object lacks part of
            :class:`Importer`.
    """
    if not isinstance(importer, Importer):
        raise ParameterError(f"{type(importer).__name__} lacks part of the Importer protocol")
    if importer.name in _IMPORTERS and not replace:
        raise ParameterError(f"importer {importer.name!r} is already registered")
    _IMPORTERS[importer.name] = importer


def unregister(name: str) -> None:
    """Remove an importer (ParameterError when there is none of that name)."""
    get(name)
    del _IMPORTERS[name]


def get(name: str) -> Importer:
    """The importer registered as ``name``; ParameterError listing the names otherwise."""
    try:
        return _IMPORTERS[name]
    except KeyError:
        raise ParameterError(f"no importer {name!r} (registered: {', '.join(_IMPORTERS)})") from None


def names() -> tuple[str, ...]:
    """The registered importers, in registration order (the order of ``kinlog import --help``)."""
    return tuple(_IMPORTERS)

