"""Export a recording's skeletons for other tools: TRC (OpenSim, Pose2Sim), C3D, CSV (wide, long).

What is exported (``topics``): by default the fused skeleton (``/fused/body``); or any
stage's channels: ``raw``/``clean``/``aligned`` (every sensor of that stage), ``fused``, or a
topic name (``/kinect/kinect1/body``, ``/clean/kinect2/body``, ``/aligned/kinect3/body``).
The long CSV takes any number of series (one ``sensor`` column); TRC, C3D and the wide CSV
take exactly one series of one body (a raw channel qualifies only if it never holds more
than one body).

Time: every skeleton series is resampled onto a uniform grid at ``rate`` (default: the
sensors' nominal rate from the recording's ``/kinect/<sensor>/info``, found along the file's
provenance inputs; else 1 / median frame interval) from its first frame; a joint is
interpolated linearly only across gaps of at most ``max_gap_s`` (default: align's
``resample.max_gap_s`` of this session, else align's default 0.1 s); longer gaps stay missing.
Raw series in the long CSV are written as recorded (several bodies per frame; the long CSV is
also kinlog's import format).

Frame: ``reference`` writes positions as stored (the reference sensor's camera frame for
aligned and fused; a sensor's own for raw and clean); ``lab`` transforms them into the lab
frame found from the data (``kinlog.stages.frames.lab_frame``: floor at y = 0, y up, x the
walking direction, z the subject's right, origin on the floor below the pelvis's mean). The
4x4 transform (lab from source) is stored in the output: TRC line-1 fields, the C3D
``KINLOG`` group, the CSV's sidecar ``<file>.json``; and returned in the summary.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kinlog.adapters.c3dfile import c3d_bytes
from kinlog.adapters.csv_long import write_csv_long
from kinlog.adapters.csv_wide import write_csv_wide
from kinlog.adapters.trc import trc_text
from kinlog.errors import EmptyInputError, InputError, KinlogError, OutputError, ParameterError
from kinlog.io import Recording, codec, read_fused, read_infos, read_raw, read_skeletons
from kinlog.io.atomic import atomic_path, atomic_write_text
from kinlog.io.reader import MAGIC
from kinlog.io.writer import is_raw_recording
from kinlog.stages.align.params import ResampleParams
from kinlog.stages.frames import apply, lab_frame
from kinlog.stages.uniform import to_uniform
from kinlog.types import RawBodies, Reason, Skeletons, TrackingState

FORMATS = ("csv", "trc", "c3d")
FRAMES = ("reference", "lab")
CSV_FORMS = ("wide", "long")
UNITS = {"m": 1.0, "mm": 1000.0}


def select(path: str | Path, topics: Sequence[str] = ()) -> tuple[list[RawBodies], list[Skeletons], list[str]]:
    """(raw series, skeleton series, resolved topic names) of ``path`` for ``topics``.

    Raises InputError for a topic the file does not have (listing the ones it has).
    """
    rec = Recording(path)
    raws: list[RawBodies] = []
    sks: list[Skeletons] = []
    names: list[str] = []
    wanted = list(topics) or ["fused"]

    def _missing(what: str) -> InputError:
        have = ", ".join(sorted(t for t in rec.channels if codec.topic_kind(t)[0] in
                                ("body", "clean", "aligned", "fused"))) or "none"
        msg = f"{rec.path}: no {what} to export (skeleton channels: {have}); choose one with --topic"
        return InputError(msg)

    for t in wanted:
        if t in ("fused", codec.FUSED_TOPIC):
            if codec.FUSED_TOPIC not in rec.channels:
                raise _missing("fused skeleton (/fused/body)")
            sks.append(read_fused(rec)[0])
            names.append(codec.FUSED_TOPIC)
            continue
        if t in ("raw", "clean", "aligned"):
            kind = "body" if t == "raw" else t
            sensors = rec.sensors(kind)
            if not sensors:
                raise _missing(f"{t} channels")
        else:
            kind, s = codec.topic_kind(t)
            if kind not in ("body", "clean", "aligned") or t not in rec.channels:
                raise _missing(f"channel {t!r}")
            sensors = [s]
        if kind == "body":
            raws += list(read_raw(rec, sensors).values())
            names += [codec.raw_topic(s) for s in sensors]
        else:
            sks += list(read_skeletons(rec, kind, sensors).values())
            names += [codec.stage_topic(kind, s) for s in sensors]
    return raws, sks, names


def raw_as_skeletons(raw: RawBodies) -> Skeletons:
    """A raw series of at most one body per frame as Skeletons (frame = the sensor's own).

    Raises ParameterError when a frame holds several bodies (clean the session first).
    """
    if raw.max_bodies > 1 and (raw.body_count > 1).any():
        msg = (f"/kinect/{raw.sensor}/body has frames with several bodies; TRC/C3D hold one skeleton: "
               "export the clean, aligned or fused channel instead")
        raise ParameterError(msg)
    n, nj = raw.n_frames, len(raw.joint_set)
    if raw.max_bodies == 0:
        pos = np.full((n, nj, 3), np.nan)
        state = np.zeros((n, nj), dtype=np.uint8)
        ids = np.zeros(n, dtype=np.uint64)
    else:
        pos = raw.positions[:, 0].copy()
        state = raw.state[:, 0].copy()
        ids = raw.body_id[:, 0].copy()
    present = (raw.body_count > 0)[:, None] & np.isfinite(pos).all(axis=2)
    pos[~present] = np.nan
    return Skeletons(
        sensor=raw.sensor, t_ns=raw.t_ns.copy(), positions=pos, valid=present,
        reason=np.where(present, Reason.OK, Reason.MISSING).astype(np.uint8),
        state=np.where(present, state, TrackingState.NOT_TRACKED).astype(np.uint8),
        correction=np.zeros(n, dtype=np.uint8), body_id=ids, frame=raw.sensor, joint_set=raw.joint_set,
    )


def frame_rate(t_ns: np.ndarray) -> float:
    """1 / median frame interval in Hz (30 for fewer than two frames)."""
    d = np.diff(np.asarray(t_ns, dtype=np.int64))
    med = float(np.median(d)) if d.size else 0.0
    return 1e9 / med if med > 0 else 30.0


# --- rate, gap bound, frame ----------------------------------------------------------


def _lineage(path: str | Path, depth: int = 4) -> Iterator[Recording]:
    """The file, then the files its provenance names as inputs (those that still exist), depth first."""
    seen: set[Path] = set()
    todo = [(Path(path), 0)]
    while todo:
        p, d = todo.pop(0)
        rp = p.resolve()
        if rp in seen or not p.is_file():
            continue
        seen.add(rp)
        try:
            rec = Recording(p)
        except KinlogError:
            continue
        yield rec
        prov = rec.provenance
        if prov is not None and d < depth:
            # input paths are recorded relative to the file's own folder (absolute in older files)
            todo += [(p.parent / i["path"], d + 1) for i in prov.inputs if i.get("path")]


def nominal_rate(path: str | Path, sensor: str) -> tuple[float, str]:
    """(rate Hz, where it came from) for a series in ``sensor``'s frame: that sensor's (else
    any sensor's) ``nominal_rate_hz`` along the file's lineage; (NaN, "") when none is recorded."""
    for rec in _lineage(path):
        if not rec.sensors("info"):
            continue
        infos = read_infos(rec)
        info = infos.get(sensor) or next(iter(infos.values()))
        if info.nominal_rate_hz > 0:
            return float(info.nominal_rate_hz), f"nominal rate of {info.sensor} ({rec.path.name})"
    return float("nan"), ""


def gap_bound(path: str | Path) -> tuple[float, str]:
    """(seconds, where it came from): align's ``resample.max_gap_s`` along the file's lineage,
    else align's default."""
    for rec in _lineage(path):
        prov = rec.provenance
        if prov is not None and prov.stage == "align":
            v = prov.params.get("resample", {}).get("max_gap_s")
            if isinstance(v, (int, float)) and v > 0:
                return float(v), f"align's resample.max_gap_s ({rec.path.name})"
    return ResampleParams().max_gap_s, "align's default resample.max_gap_s"


def _to_lab(series: list[Skeletons]) -> tuple[list[Skeletons], np.ndarray, dict[str, Any]]:
    """The series in the lab frame found from the first one (all must share one frame)."""
    frames = sorted({s.frame for s in series})
    if len(frames) > 1:
        msg = (f"--frame lab: the selected series are in different frames ({', '.join(frames)}); "
               "export one series, or the aligned/fused channels (all in the reference frame)")
        raise ParameterError(msg)
    base = series[0]
    T, diag = lab_frame(base.positions, base.valid, base.joint_set)
    out = [s.with_(positions=np.where(s.valid[..., None], apply(T, s.positions), np.nan), frame="lab")
           for s in series]
    return out, T, diag


def _guard_output(output: Path, source: Path) -> None:
    if output.resolve() == source.resolve():
        raise OutputError(f"{output}: the output would overwrite the input")
    if output.is_dir():
        raise OutputError(f"{output}: is a folder; give the file to write")
    if output.exists():
        with open(output, "rb") as fh:
            is_mcap = fh.read(8) == MAGIC
        if is_mcap and is_raw_recording(output):
            raise OutputError(f"{output}: is a raw recording; export never overwrites one")


def _matrix_text(T: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in np.asarray(T, dtype=float).ravel())


# --- the export entry point -------------------------------------------------------


def export(path: str | Path, output: str | Path, fmt: str, topics: Sequence[str] = (), *,
           units: str | None = None, rate: float | None = None, frame: str = "reference",
           max_gap_s: float | None = None, csv_form: str = "wide", overwrite: bool = True) -> dict[str, Any]:
    """Export ``topics`` of ``path`` to ``output`` in ``fmt`` (csv, trc, c3d); returns a summary.

    ``units``: ``m`` or ``mm`` (default m for csv/trc, mm for c3d; the long csv is always m).
    ``rate`` Hz and ``max_gap_s`` s: the uniform grid and the longest gap bridged (module doc).
    ``frame``: ``reference`` or ``lab``. ``csv_form``: ``wide`` or ``long``.
    The summary has ``frame``, ``transform`` (4x4 list, lab from source; identity for
    ``reference``), ``lab`` (the lab frame's diagnostics) and ``rate_hz``/``rate_source``.

    Raises ParameterError (format, units, rate, frame, several series where one is needed),
    InputError (topic missing), EmptyInputError (nothing to write), OutputError (output is the
    input or a raw recording), StageError (no lab frame from this data).
    """
    units = _check_options(fmt, units, rate, frame, max_gap_s, csv_form)
    long_csv = fmt == "csv" and csv_form == "long"
    path, output = Path(path), Path(output)
    _guard_output(output, path)
    keep_raw, series, names = _selected(path, topics, fmt, long_csv)
    summary: dict[str, Any] = {"format": fmt, "topics": names, "units": units, "output": str(output)}
    if series:
        series, grid = _on_grid(path, series, rate, max_gap_s, frame)
        summary |= grid
    elif frame == "lab":
        raise ParameterError("--frame lab: raw channels are written as recorded, in each sensor's own frame")
    if fmt == "csv":
        with atomic_path(output, overwrite=overwrite) as tmp, open(tmp, "w", newline="") as fh:
            rows = write_csv_long(fh, keep_raw, series) if long_csv else write_csv_wide(fh, series[0], units)
        side = output.with_name(output.name + ".json")
        atomic_write_text(side, json.dumps({"source": str(path), "form": csv_form} | summary, indent=2,
                                           default=str) + "\n", overwrite=overwrite)
        return summary | {"rows": rows, "form": csv_form, "sidecar": str(side)}
    _write_mocap(output, fmt, series[0], summary, overwrite)
    return summary | {"frames": series[0].n_frames, "markers": series[0].n_joints}


def _check_options(fmt: str, units: str | None, rate: float | None, frame: str, max_gap_s: float | None,
                   csv_form: str) -> str:
    """The units to write (``units``, else m, mm for c3d), after checking every option.

    Raises ParameterError naming the first bad option (see :func:`export`).
    """
    if fmt not in FORMATS:
        raise ParameterError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if frame not in FRAMES:
        raise ParameterError(f"--frame {frame!r}: expected reference or lab")
    if csv_form not in CSV_FORMS:
        raise ParameterError(f"--csv-form {csv_form!r}: expected wide or long")
    long_csv = fmt == "csv" and csv_form == "long"
    units = units or ("mm" if fmt == "c3d" else "m")
    if units not in UNITS:
        raise ParameterError(f"--units {units!r}: expected m or mm")
    if long_csv and units != "m":
        raise ParameterError("--units: the long CSV is always in metres")
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise ParameterError(f"--rate must be a positive number of Hz, got {rate}")
    if max_gap_s is not None and not (np.isfinite(max_gap_s) and max_gap_s > 0):
        raise ParameterError(f"--max-gap must be > 0 s, got {max_gap_s}")
    return units


def _selected(path: Path, topics: Sequence[str], fmt: str, long_csv: bool
              ) -> tuple[list[RawBodies], list[Skeletons], list[str]]:
    """(raw series kept as recorded, skeleton series to resample, topic names) of ``topics``
    of ``path``: the long CSV keeps raw channels raw; every other output holds exactly one
    skeleton series (raw bodies as skeletons).

    Raises ParameterError when a one-skeleton format gets several, EmptyInputError when it has no frames.
    """
    raws, sks, names = select(path, topics)
    if long_csv:
        return raws, list(sks), names
    series = [raw_as_skeletons(r) for r in raws] + sks
    if len(series) != 1:
        what = "the wide CSV" if fmt == "csv" else f"--format {fmt}"
        msg = (f"{what} holds one skeleton; {len(series)} series selected ({', '.join(names)}): "
               "pick one with --topic (or --csv-form long for several)")
        raise ParameterError(msg)
    if series[0].n_frames == 0:
        raise EmptyInputError(f"{path}: {names[0]} has no frames")
    return [], series, names


def _on_grid(path: Path, series: list[Skeletons], rate: float | None, max_gap_s: float | None, frame: str
             ) -> tuple[list[Skeletons], dict[str, Any]]:
    """``series`` (non-empty) on a uniform grid of ``rate`` Hz (else the nominal rate along
    the lineage, else 1 / the median frame interval), gaps up to ``max_gap_s`` s bridged (else
    align's), in the lab frame with ``frame = "lab"``; and the summary entries saying so
    (``rate_hz``, ``rate_source``, ``max_gap_s``, ``gap_source``, ``frame``, ``source_frame``,
    ``transform`` 4x4 list, ``lab`` diagnostics)."""
    src = series[0]
    rate_source = "--rate"
    if rate is None:
        rate, rate_source = nominal_rate(path, src.frame)
        if not np.isfinite(rate):
            rate, rate_source = frame_rate(src.t_ns), "1 / median frame interval (no nominal rate recorded)"
    if max_gap_s is None:
        max_gap_s, gap_source = gap_bound(path)
    else:
        gap_source = "--max-gap"
    series = [to_uniform(s, rate, max_gap_s) for s in series if s.n_frames]
    source_frame = src.frame
    T = np.eye(4)
    diag: dict[str, Any] = {}
    if frame == "lab":
        series, T, diag = _to_lab(series)
    return series, {"rate_hz": rate, "rate_source": rate_source, "max_gap_s": max_gap_s, "gap_source": gap_source,
                    "frame": series[0].frame if series else source_frame, "source_frame": source_frame,
                    "transform": np.asarray(T).tolist(), "lab": diag}


def _write_mocap(output: Path, fmt: str, sk: Skeletons, summary: dict[str, Any], overwrite: bool) -> None:
    """Write ``sk`` as a TRC or C3D file at ``output`` (atomic), its frame, rate source and
    transform from ``summary`` recorded in the file's header or parameters."""
    meta = {k: summary[k] for k in ("frame", "source_frame", "rate_source") if k in summary}
    units = summary["units"]
    with atomic_path(output, overwrite=overwrite) as tmp:
        if fmt == "trc":
            tmp.write_text(trc_text(sk, summary["rate_hz"], units, output.name,
                                    {f"kinlog_{k}": str(v).replace("\t", " ") for k, v in meta.items()}
                                    | {"kinlog_transform": _matrix_text(summary["transform"])}))
        else:
            tmp.write_bytes(c3d_bytes(sk, summary["rate_hz"], units, meta | {"transform": summary["transform"]}))
