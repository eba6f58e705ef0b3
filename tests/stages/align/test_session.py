"""align_session's steps (kinlog.stages.align.session): the leg-swap rounds' resampling, and no
closure reading a variable its function deletes (the ``del native`` of issue 13, ruff F821)."""

from __future__ import annotations

import dis
import types
from pathlib import Path

import numpy as np

import kinlog.stages.align
from kinlog.stages.align import align_session
from kinlog.stages.align.facing import relabel
from kinlog.stages.align.resample import resample
from kinlog.types import Correction
from tests.stages.align.test_align import K3, session

ALIGN_DIR = Path(kinlog.stages.align.__file__).parent


def _code_objects(code: types.CodeType):
    yield code
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            yield from _code_objects(c)


def test_no_function_in_align_deletes_a_variable_a_nested_scope_reads() -> None:
    """``del x`` where a nested function (closure, lambda, comprehension) reads ``x`` compiles to
    DELETE_DEREF: any later call of that nested function raises NameError. align_session did
    this (``del native`` with the closure ``resample_all`` reading ``native``; ruff F821)."""
    found = []
    for path in sorted(ALIGN_DIR.rglob("*.py")):
        for code in _code_objects(compile(path.read_text(), str(path), "exec")):
            names = [i.argval for i in dis.get_instructions(code) if i.opname == "DELETE_DEREF"]
            if names:
                found.append(f"{path.name}:{code.co_name} deletes {names}")
    assert not found


def test_a_leg_swap_round_resamples_the_relabelled_frames() -> None:
    """The path that called the closure: align finds leg swaps (>= 3 sensors), relabels the
    sensor's own frames and resamples them again. Each aligned sensor must then be exactly its
    clean input relabelled at the reported frames, resampled with its clock and transformed -
    not the resampling of the input as it came (which still has the legs crossed)."""
    sk, truth = session(3, duration=30.0, swaps=True)
    res = align_session(sk, K3)
    ref_t = res.aligned["kinect3"].t_ns
    gap = res.summary["max_gap_s"]
    js = sk["kinect3"].joint_set
    swapped = [s for s in sk if truth["swapped"][s].any()]
    assert swapped == ["kinect1", "kinect5"]  # the two side views (not mirrored)
    for s in swapped:
        found = res.leg_swaps[s]
        assert found[truth["swapped"][s]].mean() >= 0.9 and found[~truth["swapped"][s]].mean() < 0.01, s
        assert not res.calibrations[s].mirrored, s
        tf = res.calibrations[s].transform
        fixed = relabel(sk[s], js.leg_mirror, found, Correction.LEG_SWAP)
        want = resample(fixed, ref_t, res.clocks[s], gap)
        got = res.aligned[s]
        np.testing.assert_array_equal(got.positions, tf.apply(want.positions))
        np.testing.assert_array_equal(got.correction, want.correction)
        assert ((got.correction & Correction.LEG_SWAP) != 0).sum() >= found.sum() // 2, s
        stale = tf.apply(resample(sk[s], ref_t, res.clocks[s], gap).positions)
        moved = ~np.isclose(got.positions, stale, equal_nan=True).all(axis=(1, 2))
        assert moved.sum() >= found.sum() // 2, s
