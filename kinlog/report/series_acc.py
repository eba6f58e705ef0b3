"""One series' report measures accumulated over time chunks (the chunked report).

``SeriesAcc.add(sk, chunk)`` takes the series read over ``chunk.window`` (core plus overlap)
and adds what the core contributes; ``finish`` gives the same ``<series>`` entry of report.json
as ``build.series_metrics`` and a decimated ``SeriesData`` for the figures and report.rrd.
Memory: the statistics below plus a ``Decimator``: independent of the session's length but for
the heel strikes and stride rows (a few numbers per stride, ~2 KB per minute).

Exact when combined (equal to the whole-session value up to float rounding, ~1e-15 relative;
``kinlog.metrics.combine``): every bone's length std and mean, the knee angle std, coverage.
Approximate: whatever the walking axes enter (step width, heel strikes, strides, knee flexion
sign), because the axes (``gait.body_axes``) are fitted per chunk (read window) instead of over
the session; heel strikes (peak rules per chunk: dominant period, 5-95 % range), hence the
stride time, cadence, knee range per stride, the periodicity score (stride filter at 1.6 x the
chunk's median stride) and the stride table (kept strides relative to the chunk's median). The
tests (tests/report/test_report_chunked.py) bound the differences.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinlog.joints import JointSet
from kinlog.metrics.bones import bone_lengths, table1_bones
from kinlog.metrics.combine import CycleSums, Moments
from kinlog.metrics.gait import (
    BodyAxes,
    GaitResult,
    body_axes,
    heel_strikes,
    knee_angle,
    knee_flexion,
    knee_rom_per_cycle,
    set_stride_time,
    step_width,
    stride_cycles,
    toe_offs,
)
from kinlog.metrics.gait_events import GaitEvents, StrideTable, stride_table
from kinlog.report.decimate import MAX_LINE_POINTS, Decimator
from kinlog.stages.chunks import Chunk
from kinlog.types import Skeletons

SIDES = ("left", "right")
_NAN3 = np.full(3, np.nan)


def _empty_table() -> StrideTable:
    from kinlog.metrics.gait_events import PARAMETERS

    return StrideTable(np.zeros(0, dtype="<U5"), np.zeros(0, np.int64), np.zeros(0, np.int64),
                       {p: np.zeros(0) for p in PARAMETERS}, [])


def join_tables(tables: list[StrideTable]) -> StrideTable:
    """Stride tables of consecutive chunks as one (rows in time order; notes without repeats)."""
    out = _empty_table()
    if tables:
        out = StrideTable(np.concatenate([t.side for t in tables]), np.concatenate([t.start_ns for t in tables]),
                          np.concatenate([t.end_ns for t in tables]),
                          {p: np.concatenate([t.values[p] for t in tables]) for p in out.values},
                          list(dict.fromkeys(n for t in tables for n in t.notes)))
    return out


def _rows(table: StrideTable, keep: np.ndarray) -> StrideTable:
    return StrideTable(table.side[keep], table.start_ns[keep], table.end_ns[keep],
                       {p: v[keep] for p, v in table.values.items()}, list(table.notes))


def _pairs_from_core(strikes: np.ndarray, chunk: Chunk) -> np.ndarray:
    """The strikes whose consecutive pairs start in the core: from the first core strike to the
    first strike after the core (int64 ns)."""
    inside = np.flatnonzero(chunk.core(strikes))
    if inside.size == 0:
        return strikes[:0]
    return strikes[inside[0]:min(inside[-1] + 2, len(strikes))]


@dataclass
class SeriesAcc:
    """Accumulated measures of one series (see module doc). ``name``: the report.json path."""

    name: str
    js: JointSet
    bone_names: list[str] = field(default_factory=list)
    bones: Moments | None = None
    knee: Moments = field(default_factory=lambda: Moments.empty(2))
    step: Moments = field(default_factory=lambda: Moments.empty(1))
    n_valid: int = 0
    n_joint_frames: int = 0
    n_frames: int = 0
    strikes: dict[str, list[np.ndarray]] = field(default_factory=lambda: {s: [] for s in SIDES})
    rom: dict[str, list[np.ndarray]] = field(default_factory=lambda: {s: [] for s in SIDES})
    cycles: dict[str, CycleSums] = field(default_factory=lambda: {s: CycleSums(np.zeros(101)) for s in SIDES})
    tables: list[StrideTable] = field(default_factory=list)
    sources: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)
    dec: Decimator | None = None
    dec_points: int = MAX_LINE_POINTS  # the decimator's size (a worker's one-chunk part: every point)

    def add(self, sk: Skeletons, chunk: Chunk, cycle_strikes: dict[str, np.ndarray] | None = None) -> None:
        """Add the core of ``sk`` (read over ``chunk.window``); ``cycle_strikes``: side -> the
        common heel strikes of this window (int64 ns) that segment the periodicity strides."""
        pos = np.where(sk.valid[..., None], sk.positions, np.nan)
        t = sk.t_ns
        core = chunk.core_slice(t)
        if core.stop <= core.start:
            return
        axes = body_axes(pos, self.js)
        pc, tc = pos[core], t[core]
        self.n_frames += len(tc)
        names, lengths = bone_lengths(pc, self.js)
        ka = {s: knee_angle(pc, self.js, s) for s in SIDES}
        sw = step_width(pc, self.js, axes=axes) if axes.ok else np.full(len(tc), np.nan)
        self._spread(sk, core, names, lengths, ka, sw, axes)
        self._gait(t, pos, chunk, axes, cycle_strikes)
        flex = {s: knee_flexion(pc, self.js, s, axes=axes) for s in SIDES}
        t1 = table1_bones(self.js)
        values = {"flex_left": flex["left"], "flex_right": flex["right"], "knee_left": ka["left"],
                  "knee_right": ka["right"], "step": sw,
                  **{f"bone:{n}": lengths[:, i] for i, n in enumerate(names) if n in t1}}
        if self.dec is None:
            self.dec = Decimator(list(values), self.dec_points)
        self.dec.add(tc, values)

    def merge(self, part: SeriesAcc) -> None:
        """Fold in ``part``: what ``add`` of the next chunk accumulated from empty (made with
        ``dec_points`` above that chunk's frames, so its decimator holds every point). Equal bit
        for bit to that ``add`` on this accumulator: each statistic combines once per chunk as in
        ``add`` (``Moments.empty() + m`` is ``m``), lists extend in order, the points are added."""
        if part.bones is not None:
            if self.bones is None:
                self.bone_names, self.bones = part.bone_names, part.bones
            else:
                self.bones = self.bones + part.bones
        self.knee, self.step = self.knee + part.knee, self.step + part.step
        self.n_valid += part.n_valid
        self.n_joint_frames += part.n_joint_frames
        self.n_frames += part.n_frames
        for s in SIDES:
            self.strikes[s].extend(part.strikes[s])
            self.rom[s].extend(part.rom[s])
            self.cycles[s] = self.cycles[s] + part.cycles[s]
        self.tables.extend(part.tables)
        self.sources.update(part.sources)
        self.notes.extend(n for n in part.notes if n not in self.notes)
        if part.dec is not None:
            if self.dec is None:
                self.dec = Decimator(list(part.dec.names), self.dec_points)
            self.dec.add(part.dec.t_ns, part.dec.values)

    def _spread(self, sk: Skeletons, core: slice, names: list[str], lengths: np.ndarray,
                ka: dict[str, np.ndarray], sw: np.ndarray, axes: BodyAxes) -> None:
        if self.bones is None:
            self.bone_names, self.bones = names, Moments.empty(len(names))
        self.bones = self.bones + Moments.of(lengths)
        self.knee = self.knee + Moments.of(np.stack([ka[s] for s in SIDES], axis=1))
        if axes.ok:
            self.step = self.step + Moments.of(sw)
            self.sources[axes.source] += 1
        elif "walking direction undetermined (spine, hips or feet never valid)" not in self.notes:
            self.notes.append("walking direction undetermined (spine, hips or feet never valid)")
        ok = sk.valid[core] & np.isfinite(sk.positions[core]).all(axis=2)
        self.n_valid += int(ok.sum())
        self.n_joint_frames += int(ok.size)

    def _gait(self, t: np.ndarray, pos: np.ndarray, chunk: Chunk, axes: BodyAxes,
              cycle_strikes: dict[str, np.ndarray] | None) -> None:
        empty = np.zeros(0, dtype=np.int64)
        hs = {s: heel_strikes(t, pos, self.js, s, axes=axes) if axes.ok else empty for s in SIDES}
        for s in SIDES:
            self.strikes[s].append(hs[s][chunk.core(hs[s])])
            ang = knee_angle(pos, self.js, s)
            self.rom[s].append(knee_rom_per_cycle(t, ang, _pairs_from_core(hs[s], chunk)))
            seg = cycle_strikes.get(s) if cycle_strikes else None
            seg = hs[s] if seg is None else seg
            if len(seg) >= 4:
                self.cycles[s] = self.cycles[s] + CycleSums.of(
                    stride_cycles(t, ang, seg, starts=(chunk.start_ns, chunk.stop_ns)))
        if axes.ok:
            ev = GaitEvents(hs, {s: toe_offs(t, pos, self.js, s, axes=axes) for s in SIDES})
            table = stride_table(t, pos, self.js, events=ev, axes=axes)
        else:
            table = _empty_table()
            table.notes.append("walking direction undetermined (spine, hips or feet never valid)")
        self.tables.append(_rows(table, chunk.core(table.start_ns)))

    def heel_strikes(self) -> dict[str, np.ndarray]:
        """side -> every core's heel strikes, int64 ns ascending."""
        return {s: np.concatenate(v) if v else np.zeros(0, dtype=np.int64) for s, v in self.strikes.items()}

    def gait_result(self) -> GaitResult:
        """The combined gait measures as a ``GaitResult`` (per-frame arrays left empty)."""
        src = self.sources.most_common(1)[0][0] if self.sources else ""
        nan = _NAN3
        res = GaitResult(np.zeros(0, np.int64), {s: np.zeros(0) for s in SIDES}, np.zeros(0),
                         BodyAxes(nan, nan, nan, src), notes=list(self.notes))
        res.heel_strikes_ns = self.heel_strikes()
        set_stride_time(res)
        for s in SIDES:
            res.knee_rom_deg[s] = np.concatenate(self.rom[s]) if self.rom[s] else np.zeros(0)
            res.periodicity[s] = self.cycles[s].score()
        return res

    def spread(self) -> Any:
        """The combined ``build.SeriesSpread``."""
        from kinlog.report.build import SeriesSpread

        bones = self.bones if self.bones is not None else Moments.empty(0)
        knee_std = self.knee.std()
        cover = self.n_valid / self.n_joint_frames if self.n_joint_frames else float("nan")
        return SeriesSpread(bones.std(), bones.nanmean(), float(knee_std[0]), float(knee_std[1]),
                            float(self.step.std()[0]), float(self.step.nanmean()[0]), cover)

    def series_data(self) -> Any:
        """A ``build.SeriesData`` of the decimated series (figures, report.rrd)."""
        from kinlog.report.build import SeriesData

        d = self.dec
        if d is None:
            e = np.zeros(0)
            return SeriesData(self.name, np.zeros(0, np.int64), e, e, e, {}, e, e)
        v = d.values
        return SeriesData(self.name, d.t_ns, v["knee_left"], v["knee_right"], v["step"],
                          {k[5:]: y for k, y in v.items() if k.startswith("bone:")}, v["flex_left"], v["flex_right"])

