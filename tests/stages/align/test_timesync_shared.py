"""The fine clock search shares its FFT work (kinlog.stages.align.timesync): the two lateral
labellings share each column's spectra (``_block_sums`` with ``pairs``), and the global span's
symmetric sums are the first blocks of the whole overlap's. Both must give exactly the sums
the separate computations gave; the separate computation is kept here as the reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinlog.stages.align.params import TimeSyncParams
from kinlog.stages.align.timesync import (
    _block_sums,
    _channels,
    _fine_sums,
    _global_sums,
    _layout,
    _Signals,
    _standard,
    signal_channels,
)
from tests.stages.align.test_align import session

P = TimeSyncParams()


def _old_hypotheses(sig: _Signals, js, params: TimeSyncParams) -> dict[bool, tuple[np.ndarray, np.ndarray]]:
    """The global span's (reference, sensor) channels of each lateral labelling as the search
    built them before sharing: the swapped sensor channels interpolated on their own."""
    lay = sig.lay
    sym, lat, lat_sw = signal_channels(js)
    r_sym, s_sym = sig.grids(sym, sym, lay.g_ref.size, lay.g_sen.size)
    r_lat, s_lat = sig.grids(lat, lat, lay.nr_g, lay.ns_g)
    _, s_lat_sw = sig.grids(None, lat_sw, lay.nr_g, lay.ns_g)
    m = params.min_signal_std_m
    ksym = (np.nanstd(r_sym, axis=0) >= m) & (np.nanstd(s_sym, axis=0) >= m)
    klat = (np.nanstd(r_lat, axis=0) >= m) & (np.nanstd(s_lat, axis=0) >= m)
    kboth = klat & klat.reshape(-1, 2)[:, ::-1].reshape(-1)
    rs_sym, ss_sym = _standard(r_sym[:, ksym]), _standard(s_sym[:, ksym])
    r_glob = np.concatenate([rs_sym[:lay.nr_g], _standard(r_lat[:, kboth])], axis=1)
    return {False: (r_glob, np.concatenate([ss_sym[:lay.ns_g], _standard(s_lat[:, kboth])], axis=1)),
            True: (r_glob, np.concatenate([ss_sym[:lay.ns_g], _standard(s_lat_sw[:, kboth])], axis=1))}


@pytest.mark.parametrize(("sensor", "global_span_s"), [("kinect1", 120.0), ("kinect5", 120.0), ("kinect2", 15.0)])
def test_shared_sums_equal_the_separate_ones(sensor: str, global_span_s: float) -> None:
    """40 s: the global span is the whole overlap, or (15 s) its first blocks only; kinect5
    faces away (mirrored labels), kinect1 and kinect2 see the subject from the side."""
    params = dataclasses.replace(P, global_span_s=global_span_s)
    sk, _ = session(4, duration=40.0)
    ref, sen = sk["kinect3"], sk[sensor]
    lay = _layout(ref, sen, params, 0.02, 0.25)
    sig = _Signals(ref, sen, params, lay, 0.1)
    ch = _channels(sig, ref.joint_set, params, sensor, "kinect3")
    assert ch.n_sym >= 3 and ch.r_lat.shape[1] >= 2  # both kinds of channel take part
    fine = _fine_sums(ch, lay)
    got = _global_sums(ch, lay, fine)
    for swapped, (rs, ss) in _old_hypotheses(sig, ref.joint_set, params).items():
        want = _block_sums(rs, ss, lay.lag_lo + lay.base, lay.n_full, lay.block)[:lay.n_glob]
        assert got[swapped].shape == want.shape
        assert np.array_equal(got[swapped], want), swapped
    # the whole overlap's symmetric sums are what the fine step computed on its own
    want_fine = _block_sums(ch.rs_sym, ch.ss_sym, lay.lag_lo + lay.base, lay.n_full, lay.block)
    assert fine is not None and np.array_equal(fine, want_fine)
    if global_span_s < 40.0:
        assert lay.n_glob < fine.shape[0]


def test_pairs_give_the_one_to_one_sums() -> None:
    """Any pairing of columns gives, per pair, the sums of those two columns alone."""
    rng = np.random.default_rng(2)
    r = rng.normal(size=(700, 3))
    s = rng.normal(size=(760, 4))
    r[rng.random(r.shape) < 0.1] = np.nan
    s[rng.random(s.shape) < 0.1] = np.nan
    pairs = np.array([[0, 3], [2, 0], [0, 1], [1, 1]])
    got = _block_sums(r, s, -7, 15, 100, pairs)
    assert got.shape == (7, 15, 4, 6)
    for k, (i, j) in enumerate(pairs):
        one = _block_sums(r[:, [i]], s[:, [j]], -7, 15, 100)[:, :, 0]
        assert np.array_equal(got[:, :, k], one), (i, j)
    # the pair count at lag index 3 (s index = r index - 4): the pairs valid in both
    k = np.arange(r.shape[0])
    kk = k - 4
    inside = (kk >= 0) & (kk < s.shape[0])
    ok = np.isfinite(r[k[inside], 0]) & np.isfinite(s[kk[inside], 3])
    assert np.rint(got[:, 3, 0, 0].sum()) == ok.sum()
