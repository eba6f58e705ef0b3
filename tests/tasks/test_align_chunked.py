"""run_align and run_realign on a session longer than ``align.chunk_s``: the files written chunk
by chunk hold what the whole-session files hold (the same channels and messages; the same
values where nothing is estimated, i.e. the re-align)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import kinlog.adapters.simulate as sim_mod
from kinlog.io import McapOut, Recording, read_calibrations, read_skeletons, read_truth
from kinlog.stages.align import AlignParams
from kinlog.tasks.align import run_align
from kinlog.tasks.clean import run_clean
from kinlog.tasks.realign import run_realign
from kinlog.tasks.simulate import run_simulate
from tests.stages.align.test_align_chunked import assert_same_series

pytestmark = pytest.mark.slow  # a simulated session through clean and four aligns


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("chunked")
    run_simulate(sim_mod.SimConfig(duration_s=40.0, seed=3), d / "raw.mcap")
    run_clean(d / "raw.mcap", d / "clean.plain.mcap")
    # the cleaned session with the simulator's truth beside it (align copies it)
    truth = read_truth(d / "raw.mcap")
    assert truth is not None
    with McapOut(d / "clean.mcap", Recording(d / "clean.plain.mcap").provenance) as out:
        for sk in read_skeletons(d / "clean.plain.mcap", "clean").values():
            out.write_skeletons("clean", sk)
        out.write_truth(truth)
    return d


def _counts(path: Path) -> dict[str, int]:
    return {t: c.count for t, c in Recording(path).channels.items()}


def test_align_in_chunks_writes_what_the_whole_session_writes(session: Path) -> None:
    whole, chunked = session / "aligned.mcap", session / "aligned.chunked.mcap"
    p = AlignParams()
    run_align(session / "clean.mcap", whole, dataclasses.replace(p, chunk_s=0.0), rrd_path=session / "aligned.rrd")
    summ = run_align(session / "clean.mcap", chunked, dataclasses.replace(p, chunk_s=10.0),
                     rrd_path=session / "aligned.chunked.rrd")
    assert summ["chunks"]["n_chunks"] == 4
    cw, cc = _counts(whole), _counts(chunked)
    tf = {t for t in cw if t.startswith("/foxglove/tf")}
    assert {t: n for t, n in cw.items() if t not in tf} == {t: n for t, n in cc.items() if t not in tf}
    assert cw["/foxglove/scene"] > 0
    # the truth copied chunk by chunk is the truth copied whole
    tw, tc = read_truth(whole), read_truth(chunked)
    assert tw is not None and tc is not None
    assert np.array_equal(tw.t_ns, tc.t_ns) and np.array_equal(tw.world, tc.world)
    assert set(tw.poses) == set(tc.poses) and all(np.array_equal(tw.faults[s], tc.faults[s]) for s in tw.faults)
    assert (session / "aligned.chunked.rrd").stat().st_size > 0.5 * (session / "aligned.rrd").stat().st_size
    assert Recording(chunked).provenance.params["chunk_s"] == 10.0
    assert set(read_calibrations(chunked)) == set(read_calibrations(whole))


def test_realign_in_chunks_equals_whole(session: Path) -> None:
    cal = session / "aligned.cal.mcap"
    run_align(session / "clean.mcap", cal, AlignParams(chunk_s=0.0))
    whole, chunked = session / "re.whole.mcap", session / "re.chunked.mcap"
    run_realign(session / "clean.mcap", whole, AlignParams(chunk_s=0.0), calibrations_path=cal)
    run_realign(session / "clean.mcap", chunked, AlignParams(chunk_s=10.0), calibrations_path=cal)
    aw, ac = read_skeletons(whole, "aligned"), read_skeletons(chunked, "aligned")
    assert set(aw) == set(ac)
    for s, w in aw.items():
        assert_same_series(ac[s], w)
    kw, kc = read_calibrations(whole), read_calibrations(chunked)
    for s in kw:
        assert kw[s].clock_offset_ns == kc[s].clock_offset_ns and kw[s].mirrored == kc[s].mirrored
        np.testing.assert_allclose(kw[s].transform.rotation, kc[s].transform.rotation, atol=1e-12)
