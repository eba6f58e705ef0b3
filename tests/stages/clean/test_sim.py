"""The cleaner against the simulator's truth labels (short sessions, several seeds/fault mixes).

The bars below are the figures measured when this was written (docs/clean.md), minus a margin:
they guard against regressions. The issue's target (precision and recall >= 0.9) is reached
for precision on 30 s sessions (0.92 mean; 0.89-0.91 on these 20 s ones, usable joints) but
not for recall of injected gross outliers (0.86; 0.83-0.85 here): see docs/clean.md for why.
"""

from __future__ import annotations

import numpy as np
import pytest

import kinlog.adapters.simulate as sim_mod
from kinlog.joints import KINECT_V2 as JS
from kinlog.stages.clean import CleanParams, clean_session
from kinlog.types import Correction, Reason

pytestmark = pytest.mark.slow  # whole sessions through several stages, or processes


def score(sim: object, results: dict, *, count_unusable: bool = False) -> tuple[float, float]:
    """Precision and recall of rejections against ``Fault.GROSS``, in raw label order.

    Per-sample scope (default): joints the cleaner kept usable; ``count_unusable``: every
    joint, an unusable joint counting as rejected in all its frames.
    """
    tp = fp = fn = 0
    for s, r in results.items():
        g = sim_mod.gross_outlier_mask(sim, s)
        sk = r.skeletons
        rej = (sk.reason != Reason.OK) & (sk.reason != Reason.MISSING)
        if not count_unusable:
            rej &= sk.reason != Reason.UNUSABLE_JOINT
        sw = (sk.correction & Correction.LEG_SWAP) != 0
        rej[sw] = rej[sw][:, JS.leg_mirror]
        scope = np.ones_like(g) if count_unusable else np.broadcast_to(~r.unusable, g.shape)
        tp += int((rej & g & scope).sum())
        fp += int((rej & ~g & scope).sum())
        fn += int((~rej & g & scope).sum())
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1)


def headline(sim: object, results: dict) -> tuple[float, float, float, float]:
    """(precision, recall, strict precision, strict recall) on the joints kept usable, with the
    headline definition (kinlog.metrics.truth: recall over INJECTED gross outliers, precision
    over any > 10 cm error) and the strict one (GROSS both ways), in raw label order."""
    from kinlog.metrics.truth import (
        OutlierScore,
        headline_outlier_score,
        reasons_in_raw_labels,
        strict_outlier_score,
    )

    h, st = OutlierScore(0, 0, 0, 0), OutlierScore(0, 0, 0)
    for s, r in results.items():
        rs = reasons_in_raw_labels(r.skeletons)
        rep = np.isfinite(r.raw_positions).all(axis=2) & ~r.unusable[None]
        h = h + headline_outlier_score(rs, sim.truth.faults[s], rep)
        st = st + strict_outlier_score(rs, sim.truth.faults[s], rep)
    return h.precision, h.recall, st.precision, st.recall


# measured (20 s): all 0.900 / 0.853 (seed 40), 0.905 / 0.832 (41), occlusion 0.899 / 0.849 (42),
# spikes 0.799 / 0.993 (43); the paper's configuration 0.58-0.76 / 0.04-0.92
@pytest.mark.parametrize("seed,mix,p_min,r_min", [
    (40, "all", 0.87, 0.78), (41, "all", 0.87, 0.78), (42, "noise,bias,occlusion", 0.87, 0.78),
    (43, "noise,bias,spikes", 0.72, 0.94),
])
def test_headline_precision_recall_on_simulated_faults(seed: int, mix: str, p_min: float, r_min: float) -> None:
    cfg = sim_mod.SimConfig(duration_s=20.0, seed=seed, faults=sim_mod.FaultConfig.from_names(mix))
    sim = sim_mod.simulate(cfg)
    p, r, sp, sr = headline(sim, clean_session(sim.raws, CleanParams()))
    pp, rp, _, _ = headline(sim, clean_session(sim.raws, CleanParams.paper()))
    assert p >= p_min and r >= r_min, (p, r)
    assert p > pp and r > rp
    assert sp == pytest.approx(p)  # the same calls, the same precision positive
    if "occlusion" in mix:  # noise tails are gross but not injected: the strict recall is lower
        assert sr < r


def test_phase_detector_adds_drift_recall_and_confirmation_adds_precision() -> None:
    import dataclasses

    cfg = sim_mod.SimConfig(duration_s=20.0, seed=44, faults=sim_mod.FaultConfig.from_names("noise,bias,occlusion"))
    sim = sim_mod.simulate(cfg)
    d = CleanParams()
    p_on, r_on, _, _ = headline(sim, clean_session(sim.raws, d))
    p_off, r_off, _, _ = headline(sim, clean_session(sim.raws, dataclasses.replace(
        d, phase=dataclasses.replace(d.phase, enabled=False))))
    p_nc, r_nc, _, _ = headline(sim, clean_session(sim.raws, dataclasses.replace(
        d, phase=dataclasses.replace(d.phase, confirm_m=0.0))))
    assert p_on > p_off + 0.05  # the confirmation step (measured +0.08..0.10)
    assert r_nc > r_off  # the PHASE rejections of inferred drift
    assert r_on >= r_off - 0.02


def test_mirrored_twin_templates_add_drift_recall() -> None:
    """The TRACKED-only templates with mirrored twins against the first version's template of
    every sample (measured, seed 44, 20 s, occlusion: 0.885 / 0.847 against 0.900 / 0.796)."""
    import dataclasses

    cfg = sim_mod.SimConfig(duration_s=20.0, seed=44, faults=sim_mod.FaultConfig.from_names("noise,bias,occlusion"))
    sim = sim_mod.simulate(cfg)
    d = CleanParams()
    p_new, r_new, _, _ = headline(sim, clean_session(sim.raws, d))
    first = dataclasses.replace(d, phase=dataclasses.replace(d.phase, mirror=False, toward_cos=-1.0))
    p_old, r_old, _, _ = headline(sim, clean_session(sim.raws, first))
    assert r_new > r_old + 0.03
    assert p_new > p_old - 0.03


MIXES = {"all": "all", "no-occlusion": "all,-occlusion", "spikes+swaps": "noise,spikes,leg_swap,mirror"}


@pytest.mark.parametrize("seed,mix", [(11, "all"), (12, "no-occlusion"), (13, "spikes+swaps")])
def test_default_beats_paper_on_simulated_faults(seed: int, mix: str) -> None:
    cfg = sim_mod.SimConfig(duration_s=12.0, seed=seed, faults=sim_mod.FaultConfig.from_names(MIXES[mix]))
    sim = sim_mod.simulate(cfg)
    p_def, r_def = score(sim, clean_session(sim.raws, CleanParams()))
    p_pap, r_pap = score(sim, clean_session(sim.raws, CleanParams.paper()))
    assert r_def > r_pap
    if mix == "all":  # measured 0.73-0.76 / 0.48-0.52 on 30 s sessions (docs/clean.md)
        assert p_def >= 0.6 and r_def >= 0.35


@pytest.mark.parametrize("seed", [31, 32])
def test_injected_spikes_are_found(seed: int) -> None:
    from kinlog.types import Fault

    cfg = sim_mod.SimConfig(duration_s=12.0, seed=seed, faults=sim_mod.FaultConfig.from_names("noise,bias,spikes"))
    sim = sim_mod.simulate(cfg)
    found = {}
    for name, p in (("default", CleanParams()), ("paper", CleanParams.paper())):
        res = clean_session(sim.raws, p)
        hit = tot = 0
        for s, r in res.items():
            spike = (sim.truth.faults[s] & np.uint16(Fault.SPIKE)) != 0
            rej = r.skeletons.reason != Reason.OK
            hit += int((spike & rej).sum())
            tot += int(spike.sum())
        found[name] = hit / max(tot, 1)
    assert found["default"] >= 0.9
    assert found["default"] >= found["paper"]


@pytest.mark.parametrize("seed", [21, 22])
def test_leg_swaps_found_and_mirror_left_alone(seed: int) -> None:
    cfg = sim_mod.SimConfig(duration_s=15.0, seed=seed,
                            faults=sim_mod.FaultConfig.from_names("noise,bias,leg_swap,mirror"))
    sim = sim_mod.simulate(cfg)
    res = clean_session(sim.raws, CleanParams())
    from kinlog.adapters.simulate.labels import relabel_mask

    tp = fp = fn = 0
    for s, r in res.items():
        true_swap, mirrored = relabel_mask(sim, s)
        found = (r.skeletons.correction & Correction.LEG_SWAP) != 0
        tp += int((found & true_swap).sum())
        fp += int((found & ~true_swap).sum())
        fn += int((~found & true_swap).sum())
    assert tp / max(tp + fp, 1) >= 0.9
    assert tp / max(tp + fn, 1) >= 0.9
