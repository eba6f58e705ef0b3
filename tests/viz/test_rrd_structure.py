"""The .rrd files of a demo session, read back with rerun's Python API (rerun.chunk.RrdReader):
one session layout, view coordinates on every 3D root, the session-time timeline, labels off,
recording name and properties, one colour per sensor, sizes below the raw recording's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from kinlog.viz.rr import SENSOR_COLORS, TIMELINE
from kinlog.viz.session import session_in_folder

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes

STAGE_RRDS = ("clean.rrd", "aligned.rrd", "fused.rrd", "report.rrd")
ROOTS_3D = {"clean.rrd": ("/raw", "/clean"), "aligned.rrd": ("/aligned",), "fused.rrd": ("/fused",)}
LUF = [4, 1, 5]  # rerun's ViewCoordinates codes: Left, Up, Forward


def chunks(path: Path) -> list:
    return list(RrdReader(path).stream())


def static_rows(path: Path) -> dict[tuple[str, str], object]:
    """(entity, component) -> value of every static chunk in the recording store."""
    out: dict[tuple[str, str], object] = {}
    for c in chunks(path):
        if c.is_static:
            row = c.to_record_batch().to_pylist()[-1]
            for k, v in row.items():
                if k != "rerun.controls.RowId":
                    out[(c.entity_path, k)] = v
    return out


def activation(path: Path) -> list[tuple[bool, bool]]:
    """(make_active, make_default) of each blueprint activation command in a file."""
    exe = str(Path(sys.executable).with_name("rerun"))
    text = subprocess.run([exe, "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    out = []
    for line in text.splitlines():
        if line.startswith("BlueprintActivationCommand"):
            out.append(("make_active: true" in line, "make_default: true" in line))
    return out


def test_stage_blueprints_are_defaults_never_active(session):
    for name in STAGE_RRDS:
        r = RrdReader(session / name)
        assert len(r.recordings()) == 1 and len(r.blueprints()) == 1, name
        assert activation(session / name) == [(False, True)], name


def test_session_blueprint_is_the_one_active(session):
    from kinlog.viz.blueprint import save_blueprint

    rbl = save_blueprint(session / "kinlog.rbl")
    assert activation(rbl) == [(True, True)]
    ids = {RrdReader(session / n).recordings()[0].recording_id for n in STAGE_RRDS}
    assert len(ids) == 1  # one recording: the session


def test_view_coordinates_on_every_3d_root(session):
    for name, roots in ROOTS_3D.items():
        st = static_rows(session / name)
        for root in roots:
            assert st.get((root, "ViewCoordinates:xyz")) == [LUF], (name, root)


def test_session_time_is_a_duration_from_the_session_start(session):
    info = session_in_folder(session)
    assert info is not None and not info.wall_clock  # the simulator's clock starts near 0
    for name in STAGE_RRDS:
        timelines = set()
        first = []
        for c in chunks(session / name):
            if c.is_static:
                continue
            timelines.update(c.timeline_names)
            col = c.to_record_batch().column(TIMELINE)
            assert str(col.type) == "duration[ns]", name
            first.append(np.asarray(col.cast("int64"))[0])
        assert timelines == {TIMELINE}, name
        # the demo's first frames arrive within its first 100 ms: never 1970, never far away
        assert 0 <= min(first) < 100_000_000, (name, min(first))


def test_labels_off_and_joint_names_in_the_annotation_context(session):
    for name in ROOTS_3D:
        st = static_rows(session / name)
        points = {c.entity_path for c in chunks(session / name) if not c.is_static
                  and "Points3D:positions" in c.to_record_batch().schema.names}
        assert points, name
        for e in points:
            assert st.get((e, "Points3D:show_labels")) == [False], (name, e)
        ctx = [v for (e, k), v in st.items() if k == "AnnotationContext:context"]
        assert ctx, name
        labels = [a["label"] for a in ctx[0][0][0]["class_description"]["keypoint_annotations"]]
        assert labels[:4] == ["SpineBase", "SpineMid", "Neck", "Head"]


def test_one_colour_per_sensor_and_the_recording_properties(session):
    st = static_rows(session / "aligned.rrd")
    ctx = st[("/aligned", "AnnotationContext:context")][0]
    by_label = {c["class_description"]["info"]["label"]: c["class_description"]["info"]["color"] for c in ctx}
    for i in range(5):
        r, g, b, a = SENSOR_COLORS[i]
        assert by_label[f"kinect{i + 1}"] == (r << 24) | (g << 16) | (b << 8) | a
    assert st[("/__properties", "RecordingInfo:name")] == [session.name]
    flat = {k: v[0] for (e, k), v in st.items() if e == "/__properties/session"}
    assert flat["subject"] == "simulated" and flat["pipeline"] == "default"
    assert flat["session_id"] == session_in_folder(session).session_id


def test_stage_rrds_no_larger_than_the_raw_recording(session):
    raw = (session / "raw.mcap").stat().st_size
    for name in ("clean.rrd", "aligned.rrd", "fused.rrd"):
        assert (session / name).stat().st_size <= raw, name


def test_simulation_rrd_roots_labels_and_layout(tmp_path):
    from kinlog.adapters.simulate import SimConfig
    from kinlog.tasks.simulate import run_simulate

    run_simulate(SimConfig(duration_s=2, seed=4), tmp_path / "raw.mcap", rrd_path=tmp_path / "raw.rrd")
    st = static_rows(tmp_path / "raw.rrd")
    assert st[("/raw", "ViewCoordinates:xyz")] == [LUF] and st[("/truth", "ViewCoordinates:xyz")] == [LUF]
    joints = [e for (e, k) in st if k == "Points3D:show_labels"]
    assert "/truth/world/skeleton" in joints and any(e.endswith("/joints") for e in joints)
    assert all(st[(e, "Points3D:show_labels")] == [False] for e in joints)
    assert activation(tmp_path / "raw.rrd") == [(False, True)]
    assert st[("/__properties/session", "subject")] == ["simulated"]


def test_knee_plots_are_clinical_flexion(session):
    """report.rrd's knee series: flexion 0 deg straight, positive when bent (issue 15), the
    paper's 180-deg-straight angle nowhere in the viewer."""
    values: list[float] = []
    entities = set()
    for c in chunks(session / "report.rrd"):
        entities.add(c.entity_path)
        if c.entity_path == "/report/knee_flexion/truth/left" and not c.is_static:
            batch = c.to_record_batch()
            col = next(n for n in batch.schema.names if n.endswith("Scalars:scalars"))
            values += [v for row in batch.column(col).to_pylist() for v in (row or [])]
    assert not any(e.startswith("/report/knee_angle") for e in entities)
    v = np.asarray(values, dtype=float)
    assert v.size > 100
    # the simulated walker's knee: about 5-61 deg of flexion per stride (docs/simulator.md)
    assert -5 < np.nanmin(v) < 15 and 45 < np.nanmax(v) < 75, (np.nanmin(v), np.nanmax(v))
