"""Files kinlog writes are plain MCAP + protobuf: other tools read them without kinlog."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from kinlog.io import McapOut, Provenance
from kinlog.types import SensorInfo
from tests.conftest import make_raw, rerun_cli

PLAIN_READER = r"""
import json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
assert "kinlog" not in sys.modules
out = {}
with open(sys.argv[1], "rb") as fh:
    reader = make_reader(fh, decoder_factories=[DecoderFactory()])
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        if channel.topic.endswith("/body"):
            b = decoded.bodies[0] if decoded.bodies else None
            out.setdefault(channel.topic, []).append(list(b.position)[:3] if b else None)
assert "kinlog" not in sys.modules
print(json.dumps(out))
"""


@pytest.fixture
def session(tmp_path, rng):
    p = tmp_path / "raw.mcap"
    raws = [make_raw(s, 25, rng, nan_share=0.0) for s in ("kinect1", "kinect2")]
    with McapOut(p, Provenance("simulate", "s")) as out:
        for r in raws:
            out.write_raw(r, SensorInfo(r.sensor))
    return p, raws


def test_plain_mcap_protobuf_reader_decodes_without_kinlog(session, tmp_path):
    p, raws = session
    r = subprocess.run([sys.executable, "-I", "-c", PLAIN_READER, str(p)], capture_output=True, text=True,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    for raw in raws:
        first = [row for row in got[f"/kinect/{raw.sensor}/body"]]
        expect = [raw.positions[f, 0, 0].tolist() if raw.body_count[f] else None for f in range(raw.n_frames)]
        assert first == expect


def test_rerun_mcap_check_passes(session):
    exe = rerun_cli()
    if exe is None:
        pytest.skip("rerun CLI not found (it ships with rerun-sdk)")
    p, _ = session
    r = subprocess.run([exe, "mcap", "check", str(p)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "/kinect/kinect1/body" in r.stdout + r.stderr
