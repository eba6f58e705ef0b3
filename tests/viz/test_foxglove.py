"""/foxglove/scene and /foxglove/tf (kinlog/viz/foxglove.py): hand-checked geometry, and the
demo's fused.mcap / aligned.mcap decoded with mcap + mcap-protobuf-support alone (no kinlog)."""

from __future__ import annotations

import foxglove_schemas_protobuf  # noqa: F401  (the foxglove extra, which make installs)
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import kinlog.viz.foxglove as fx
from kinlog.types import Calibration, RigidTransform
from kinlog.viz.level import IDENTITY


def test_scene_spheres_bones_and_axes():
    pos = np.array([[[1.0, 2.0, 3.0], [1.0, 1.0, 3.0], [np.nan] * 3],
                    [[0.0, 1.0, 2.0], [0.0, 0.5, 2.0], [0.0, 0.0, 2.0]]])
    valid = np.array([[True, True, False], [True, True, True]])
    sk = fx.SceneSkeleton("kinect1", np.array([10, 20]), pos, valid, (255, 0, 0, 255))
    bones = np.array([[0, 1], [1, 2]])
    upd = fx.scene_updates([sk], bones, IDENTITY)
    assert [t for t, _ in upd] == [10, 20]
    e0 = upd[0][1].entities[0]
    assert e0.id == "kinect1" and e0.frame_id == "world" and len(e0.spheres) == 2
    # reference (x left, y up, z forward) -> world (x forward, y left, z up): (1, 2, 3) -> (3, 1, 2)
    p = e0.spheres[0].pose.position
    assert (p.x, p.y, p.z) == (3.0, 1.0, 2.0)
    assert len(e0.lines[0].points) == 2  # only bone 0-1: joint 2 is missing in frame 0
    assert len(upd[1][1].entities[0].lines[0].points) == 4
    assert e0.spheres[0].color.r == 1.0 and e0.spheres[0].color.g == 0.0


def test_frame_transform_puts_the_kinect_up_axis_on_world_z():
    cal = Calibration(sensor="kinect2", reference="kinect3",
                      transform=RigidTransform(rotation=np.eye(3), translation=np.array([0.5, 0.0, 0.0])),
                      rms_residual_m=np.zeros(25), method="test")
    (t, msg), = fx.frame_transforms({"kinect2": cal}, IDENTITY, 7)
    assert t == 7 and msg.parent_frame_id == "world" and msg.child_frame_id == "kinect2"
    r = Rotation.from_quat([msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w])
    np.testing.assert_allclose(r.apply([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0], atol=1e-12)  # Kinect y up -> z up
    np.testing.assert_allclose([msg.translation.x, msg.translation.y, msg.translation.z], [0.0, 0.5, 0.0])


@pytest.mark.slow
def test_demo_files_carry_the_foxglove_channels(session):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    for name, entities in (("fused.mcap", {"fused"}), ("aligned.mcap", {f"kinect{i}" for i in range(1, 6)})):
        seen: set[str] = set()
        tf: set[str] = set()
        n_scene = 0
        with open(session / name, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name
                       for c in reader.get_summary().channels.values()}
            assert schemas["/foxglove/scene"] == "foxglove.SceneUpdate"
            assert schemas["/foxglove/tf"] == "foxglove.FrameTransform"
            for _s, ch, msg, dec in reader.iter_decoded_messages(topics=["/foxglove/scene", "/foxglove/tf"]):
                if ch.topic == "/foxglove/tf":
                    tf.add(dec.child_frame_id)
                    continue
                n_scene += 1
                assert msg.log_time == dec.entities[0].timestamp.ToNanoseconds()
                for e in dec.entities:
                    seen.add(e.id)
                    assert 0 < len(e.spheres) <= 25 and len(e.lines[0].points) % 2 == 0
        assert seen == entities, name
        assert tf == {f"kinect{i}" for i in range(1, 6)}, name
        assert n_scene > 500, name  # ~20 s at 30 Hz


@pytest.mark.slow
def test_pipeline_off_switch(session, tmp_path):
    from kinlog.io import Recording
    from kinlog.stages.fuse import FuseParams
    from kinlog.tasks.fuse import run_fuse

    off = run_fuse(session / "aligned.mcap", tmp_path / "off.mcap", FuseParams(foxglove=False))
    assert "foxglove" not in off
    assert not [t for t in Recording(tmp_path / "off.mcap").channels if t.startswith("/foxglove/")]
    on = run_fuse(session / "aligned.mcap", tmp_path / "on.mcap", FuseParams())
    assert on["foxglove"] == "written"
    assert {"/foxglove/scene", "/foxglove/tf"} <= set(Recording(tmp_path / "on.mcap").channels)
