"""STPP on its home ground and π handling (issue 9, item 6).

Home ground: ``stpp-home`` (20 books 8-12 cm apart at 1 m, two antennas at 0.30 / 0.60 m,
16 hopping channels, continuous motion, low multipath). The hard case is STPP's cart speed
(0.3 m/s) with a third of the simulator's read rate, where STPP without its reference
steps orders 0.55 of tags exactly (20 scenes) where ``mobitagbot-mf`` orders 0.96.
Thresholds sit below what ``tagorder bench stpp --only home --only pi`` measures
(bench/results/stpp.md), with margin. The 20-seed versions of the STPP checks are marked
slow; the hologram checks take seconds (20 sparse scenes: about 4 s).
"""

from __future__ import annotations

import numpy as np
import pytest

from tagorder import sim
from tagorder.localize import Context, get_method
from tagorder.localize.preprocess import detect_pi_ambiguity
from tagorder.order import assign_ranks
from tagorder.pipeline import prepare, search_region
from tagorder.sim import scene_for

SPARSE_CART = {"speed_m_s": 0.3, "read_miss_prob": 0.7}


def _exact(preset: str, seeds: range, variants: dict[str, dict], **overrides) -> dict:
    """Pooled exact-order accuracy of each STPP/hologram variant over the seeds."""
    from tagorder.bench.stpp import x_hits

    hits = dict.fromkeys(variants, 0)
    n = dict.fromkeys(variants, 0)
    for seed in seeds:
        b = sim.simulate(preset, seed=seed, **overrides)
        work, _ = prepare(b)
        xyz = work.reads.antenna_xyz_m
        ctx = Context(work.survey, work.poses, search_region(work.survey, work.poses, xyz))
        tags = list(work.reads.by_tag())
        for name, (method, opts) in variants.items():
            est, _ = get_method(method, **opts).locate(tags, ctx)
            e, _, k = x_hits(assign_ranks(est), b.truth)
            hits[name] += e
            n[name] += k
    return {v: hits[v] / n[v] for v in variants}


def test_home_preset_is_stpps_home_ground() -> None:
    sc = scene_for("stpp-home", 0)
    assert (sc.spacing_min_m, sc.spacing_max_m) == (0.08, 0.12)
    assert sc.shelf_distance_m == 1.0 and sc.environment == "low"
    assert sc.motion == "continuous" and len(sc.channels()[0]) == 16
    heights = [o[2] for o in sc.antenna_offsets_m]
    assert len(heights) == 2 and heights[0] != heights[1]
    pi = scene_for("stpp-home-pi", 0)
    assert pi.pi_ambiguity and pi.pi_flip_prob == 0.3


def test_pi_flip_prob_sets_the_share_of_flipped_reads() -> None:
    b = sim.simulate("stpp-home", seed=1, speed_m_s=0.3, channel_offsets=False,
                     tag_offsets=False, antenna_phase_offsets=False, pi_ambiguity=True,
                     pi_flip_prob=0.3, phase_noise_rad=0.0, phase_noise_max_rad=0.0,
                     multipath=False, tag_channel_offset_std_rad=0.0, shadowing=False,
                     phase_bits=0)
    clean = sim.simulate("stpp-home", seed=1, speed_m_s=0.3, channel_offsets=False,
                         tag_offsets=False, antenna_phase_offsets=False,
                         phase_noise_rad=0.0, phase_noise_max_rad=0.0, multipath=False,
                         tag_channel_offset_std_rad=0.0, shadowing=False, phase_bits=0)
    assert len(b.reads) == len(clean.reads)
    d = np.abs(np.angle(np.exp(1j * (b.reads.phase_rad - clean.reads.phase_rad))))
    share = float(np.mean(d > np.pi / 2))
    assert 0.27 < share < 0.33
    with pytest.raises(ValueError, match="pi_flip_prob"):
        scene_for("stpp-home", 0, pi_flip_prob=1.5)


def test_stpp_home_ground_sparse_cart_10_seeds() -> None:
    acc = _exact("stpp-home", range(10), {"stpp": ("stpp", {})}, **SPARSE_CART)
    assert acc["stpp"] >= 0.9


def test_pi_detector_sees_sparse_rows() -> None:
    """A row read once every few cm (a fast cart) still shows its flips; clean rows and
    smooth rows with the same spacing are not declared."""
    rng = np.random.default_rng(3)
    s = np.sort(rng.uniform(0.0, 1.0, 40))
    truth = 38.6 * np.sqrt(1.0 + (s - 0.5) ** 2) + rng.normal(0.0, 0.1, len(s))
    row = np.zeros(len(s), dtype=np.int64)
    flips = rng.random(len(s)) < 0.3
    assert detect_pi_ambiguity(np.mod(truth + np.pi * flips, 2 * np.pi), row, s)
    assert not detect_pi_ambiguity(np.mod(truth, 2 * np.pi), row, s)


def test_pi_handling_never_worse_than_none_fast() -> None:
    """30 % of reads flipped, STPP's cart: with π handling both STPP and the hologram
    order the shelf (bench: 100 % over 20 scenes), without it they do not (8-10 %)."""
    variants = {"stpp": ("stpp", {}), "stpp off": ("stpp", {"half_wave": False}),
                "mf": ("mobitagbot-mf", {}),
                "mf off": ("mobitagbot-mf", {"pi_ambiguity": False})}
    acc = _exact("stpp-home-pi", range(3), variants, speed_m_s=0.3)
    assert acc["stpp"] >= acc["stpp off"] and acc["mf"] >= acc["mf off"]
    assert acc["stpp"] >= 0.9 and acc["mf"] >= 0.9
    assert acc["stpp off"] < 0.5  # the flips matter here: the check can fail


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [{}, {"speed_m_s": 0.3}, SPARSE_CART],
                         ids=["robot", "cart", "sparse-cart"])
def test_stpp_home_ground_20_seeds(overrides) -> None:
    variants = {"stpp": ("stpp", {}), "mf": ("mobitagbot-mf", {})}
    acc = _exact("stpp-home", range(20), variants, **overrides)
    assert acc["stpp"] >= 0.9
    assert acc["mf"] >= 0.9


@pytest.mark.slow
def test_sparse_cart_is_hard_without_the_reference_steps() -> None:
    """The home-ground test is not vacuous: STPP without its reference-profile steps
    orders about half the tags there (bench: 54.8 %)."""
    off = {"scan": False, "verify": 0.0, "refine_channels": 0}
    acc = _exact("stpp-home", range(20), {"stpp": ("stpp", {}), "off": ("stpp", off)},
                 **SPARSE_CART)
    assert acc["off"] < 0.75 <= acc["stpp"] - 0.15


@pytest.mark.slow
@pytest.mark.parametrize(("preset", "overrides"), [
    ("stpp-home-pi", {"speed_m_s": 0.3}), ("stpp-home-pi", SPARSE_CART),
    ("mobitagbot-prevalent", {"pi_ambiguity": True, "pi_flip_prob": 0.3,
                              "spacing_min_m": 0.01, "spacing_max_m": 0.03})],
    ids=["home-pi", "home-pi-sparse", "prevalent-pi"])
def test_pi_handling_never_worse_than_none_20_seeds(preset, overrides) -> None:
    variants = {"stpp": ("stpp", {}), "stpp off": ("stpp", {"half_wave": False}),
                "mobitagbot-mf": ("mobitagbot-mf", {}),
                "mobitagbot-mf off": ("mobitagbot-mf", {"pi_ambiguity": False})}
    acc = _exact(preset, range(20), variants, **overrides)
    for m in ("stpp", "mobitagbot-mf"):
        assert acc[m] >= acc[f"{m} off"], (m, acc)


def test_sparse_tags_take_the_surveys_pi_verdict() -> None:
    """At a third of the read rate some tags have too few close reads for their own π
    test; they take the survey's verdict: doubled phases where the reader flips, single
    ones where it does not (and every tag says which verdict it took)."""
    from tagorder.pipeline import locate_bundle

    for preset, mult in (("stpp-home-pi", 2), ("stpp-home", 1)):
        took = []
        for seed in range(3):
            res = locate_bundle(sim.simulate(preset, seed=seed, **SPARSE_CART), "default")
            assert all(e.info["pi_source"] in ("tag", "survey", "none") for e in res.tags)
            assert not any("pi_alt" in e.info for e in res.tags)
            took += [e.info["phase_mult"] for e in res.tags if e.info["pi_source"] == "survey"]
        assert took and set(took) == {mult}, (preset, took)


def test_pi_ambiguity_option_is_checked() -> None:
    """``-o pi_ambiguity=none`` arrives as the string 'none', which is truthy: refused,
    not taken for "always double the phases"."""
    assert get_method("default", pi_ambiguity=None).pi_ambiguity is None
    assert get_method("mobitagbot-mf", pi_ambiguity=np.bool_(True)).pi_ambiguity is True
    for bad in ("none", 1, "true"):
        with pytest.raises(ValueError, match="pi_ambiguity"):
            get_method("default", pi_ambiguity=bad)


def test_survey_pi_verdict_needs_enough_tags() -> None:
    from tagorder.localize.default import survey_pi
    from tagorder.localize.preprocess import PI_MIN_TAGS
    from tagorder.model import TagEstimate

    def survey(n_stats: int, stats: tuple[float, float, float]) -> list[TagEstimate]:
        ests = [TagEstimate(f"T{i}", 0.1 * i, 1.0, 0.5, 0.1 * i,
                            info={"pi_stats": stats, "phase_mult": 2})
                for i in range(n_stats)]
        alt = TagEstimate("S", 0.55, 1.0, 0.5, 0.55, info={"phase_mult": 2})
        ests.append(TagEstimate("S", 0.5, 1.0, 0.5, 0.5,
                                info={"phase_mult": 1, "pi_alt": alt}))
        survey_pi(ests)
        return ests

    flipped = (0.3, 0.9, 0.4)  # R(e^{jΔ}) far below R(e^{j2Δ}): flips
    got = survey(PI_MIN_TAGS, flipped)[-1]
    assert (got.x_m, got.info["pi_source"], got.info["phase_mult"]) == (0.55, "survey", 2)
    few = survey(PI_MIN_TAGS - 1, flipped)[-1]
    assert (few.x_m, few.info["pi_source"], few.info["phase_mult"]) == (0.5, "none", 1)
    clean = survey(PI_MIN_TAGS, (0.95, 0.9, 0.02))
    assert clean[-1].x_m == 0.5 and "pi_alt" not in clean[-1].info
    assert clean[-1].info["pi_source"] == "survey"
    survey_pi(clean)  # idempotent: the alternative is used up, the labels stay
    assert clean[-1].x_m == 0.5 and clean[-1].info["pi_source"] == "survey"


def test_survey_pi_orders_sparse_flipped_shelves_better() -> None:
    """20 scenes of the sparse cart with 30 % of reads flipped (4 s): the survey's verdict
    orders at least 0.35 of the tags exactly and 0.08 more than each tag's own verdict
    alone (measured 0.450 / 0.285); flip-free, the same orders (0.795 both)."""
    v = {"default": ("default", {}), "tag only": ("default", {"survey_pi": False})}
    acc = _exact("stpp-home-pi", range(20), v, **SPARSE_CART)
    assert acc["default"] >= 0.35 and acc["default"] - acc["tag only"] >= 0.08, acc
    clean = _exact("stpp-home", range(10), v, **SPARSE_CART)
    assert clean["default"] == clean["tag only"], clean


def test_streamed_survey_takes_the_same_pi_verdict(tmp_path) -> None:
    """The verdict is given in the whole-survey phase from the tags' own statistics, so
    two stream workers give the in-memory result."""
    from streamcheck import streamed_and_in_memory

    b = sim.simulate("stpp-home-pi", seed=0, **SPARSE_CART)
    got, ref = streamed_and_in_memory(b, tmp_path, batch_tags=4)
    assert any(t.info["pi_source"] == "survey" for t in got.tags)
    assert [t.info["phase_mult"] for t in got.tags] == [t.info["phase_mult"] for t in ref.tags]
