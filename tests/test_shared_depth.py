"""Session 19: default's second pass at the survey's median depth (module docstring of
tagorder.localize.default, item 12) and the pipeline's second per-tag pass."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagorder import sim
from tagorder.localize import Context, get_method
from tagorder.localize.default import (
    OWN_DEPTH_KEY,
    SHARED_DEPTH_DROP,
    SHARED_DEPTH_M,
    SHARED_DEPTH_MAX_TAGS,
    DefaultLocalizer,
)
from tagorder.model import TagEstimate
from tagorder.pipeline import locate, locate_bundle
from tagorder.pipeline.core import prepare
from tagorder.pipeline.sources import MemorySource, open_source

ON = 0.03  # the adopted half-width (SHARED_DEPTH_M, on since session 21)
OPTS = {"shared_depth_m": ON}


def _est(epc: str, y: float, peak: float) -> TagEstimate:
    return TagEstimate(epc=epc, x_m=0.1, y_m=y, z_m=0.4, order_key=0.1, confidence=0.0,
                       info={"peak": peak})


def _ctx(bundle) -> Context:
    return MemorySource(bundle).context()


@pytest.fixture(scope="module")
def scene():
    return sim.simulate("mobitagbot-prevalent", seed=7, environment="matched", n_tags=10)


def test_on_by_default_and_off_with_zero(scene):
    assert SHARED_DEPTH_M == ON and DefaultLocalizer().shared_depth_m == ON
    ests = [_est(str(i), 1.0, 0.9) for i in range(8)]
    assert DefaultLocalizer(shared_depth_m=0).second_context(ests, _ctx(scene)) is None
    off = locate_bundle(scene, "default", options={"shared_depth_m": 0}).tags
    assert all("depth" not in t.info for t in off)
    on = locate_bundle(scene, "default").tags
    assert {t.info["depth"] for t in on} <= {"shared", "own"} and len(on) == len(off)
    # the own-depth copies handed to the whole-survey phase never reach the result
    assert all(not any(k.startswith("_own") for k in t.info) for t in on)


def test_second_context_holds_the_depth_about_the_median(scene):
    loc = DefaultLocalizer(shared_depth_m=ON)
    ctx = _ctx(scene)
    ests = [_est(str(i), y, 0.9) for i, y in enumerate([0.9, 0.95, 1.0, 1.02, 1.3, 0.7])]
    ctx2 = loc.second_context(ests, ctx)
    y = float(np.median([e.y_m for e in ests]))
    assert ctx2.region_m[1].tolist() == pytest.approx([y - ON, y + ON])
    np.testing.assert_array_equal(ctx2.region_m[[0, 2]], ctx.region_m[[0, 2]])
    np.testing.assert_array_equal(ctx.region_m, _ctx(scene).region_m)  # not changed
    # within the region: a median at its edge keeps a window inside it
    lo = float(ctx.region_m[1, 0])
    edge = [_est(str(i), lo, 0.9) for i in range(6)]
    w = loc.second_context(edge, ctx).region_m[1]
    assert w[0] == lo and w[1] == pytest.approx(lo + ON)
    # off, too few tags with a depth, or more than a shelf's worth: one pass
    assert DefaultLocalizer(shared_depth_m=0).second_context(ests, ctx) is None
    assert loc.second_context(ests[:4], ctx) is None
    many = [_est(str(i), 1.0, 0.9) for i in range(SHARED_DEPTH_MAX_TAGS + 1)]
    assert loc.second_context(many, ctx) is None
    assert loc.second_context(many[:SHARED_DEPTH_MAX_TAGS], ctx) is not None
    assert loc.second_context(ests[:4] + [_est("x", float("nan"), 0.9)], ctx) is None
    # a known depth (a region no deeper than the window): no second pass
    known = replace(ctx, region_m=np.array(ctx.region_m, dtype=float))
    known.region_m[1] = (1.0, 1.0)
    assert loc.second_context(ests, known) is None


def test_the_shared_depth_is_the_median_of_three_candidates_medians(scene):
    # a sparse survey's short pairs at the region's bound, its long and coherent
    # placements near the truth: the window follows the two that agree
    loc = DefaultLocalizer(shared_depth_m=ON)
    ctx = _ctx(scene)
    ests = [_est(str(i), 0.80, 0.9) for i in range(6)]
    for i, e in enumerate(ests):
        e.info["long"] = {"y_m": 1.00 + 0.002 * i}
        e.info["rows"] = {"y_m": 1.02 - 0.002 * i}
    y_long = float(np.median([e.info["long"]["y_m"] for e in ests]))
    y_rows = float(np.median([e.info["rows"]["y_m"] for e in ests]))
    w = loc.second_context(ests, ctx).region_m[1]
    y = float(np.median([0.80, y_long, y_rows]))
    assert y_long < y_rows and y == pytest.approx(y_long)
    assert w.tolist() == pytest.approx([y - ON, y + ON])
    # tags without those candidates count in their medians only where they have them
    ests[0].info.pop("rows")
    ests[1].info["long"] = {"y_m": float("nan")}
    w2 = loc.second_context(ests, ctx).region_m[1]
    y2 = float(np.median([0.80, np.median([e.info["long"]["y_m"] for e in ests[:1] + ests[2:]]),
                          np.median([e.info["rows"]["y_m"] for e in ests[1:]])]))
    assert w2.tolist() == pytest.approx([y2 - ON, y2 + ON])
    # with only the short pairs' depths: their median, as before
    bare = [_est(str(i), y, 0.9) for i, y in enumerate([0.9, 0.95, 1.0, 1.02, 1.3])]
    w3 = loc.second_context(bare, ctx).region_m[1]
    assert w3.tolist() == pytest.approx([1.0 - ON, 1.0 + ON])


def test_combine_keeps_a_tag_whose_own_depth_fits_clearly_better():
    loc = DefaultLocalizer(shared_depth_m=ON)
    first = [_est(str(i), 1.0 + 0.01 * i, 0.80) for i in range(6)]
    drop = SHARED_DEPTH_DROP * 0.80
    peaks = [0.82, 0.80, 0.80 - 0.5 * drop, 0.80 - 2 * drop, 0.5]
    second = [_est(str(i), 1.02, p) for i, p in enumerate(peaks)]  # tag 5 not placed
    out = loc.combine_passes(first, second)
    assert [e.info["depth"] for e in out] == ["shared", "shared", "shared", "own", "own", "own"]
    assert [e is s for e, s in zip(out[:3], second[:3], strict=True)] == [True] * 3
    assert all(e is f for e, f in zip(out[3:], first[3:], strict=True))
    y = float(np.median([e.y_m for e in first]))
    assert all(e.info["shared_depth_m"] == pytest.approx(y) for e in out)
    # the whole-survey phase on estimates already combined: nothing changes
    again = loc.combine_passes(out, list(out))
    assert all(a is b for a, b in zip(again, out, strict=True))
    assert loc.combine_passes(out, out) is out


def test_options_validated():
    for bad in (-0.01, float("nan"), True, "0.03"):
        with pytest.raises(ValueError, match="shared_depth_m"):
            DefaultLocalizer(shared_depth_m=bad)
    for bad in (-0.1, 1.5, True):
        with pytest.raises(ValueError, match="shared_depth_drop"):
            DefaultLocalizer(shared_depth_drop=bad)


def test_the_pipeline_and_the_method_alone_run_both_passes(scene):
    res = locate_bundle(scene, "default", options=OPTS)
    assert {t.info["depth"] for t in res.tags} <= {"shared", "own"}
    assert len({t.info["shared_depth_m"] for t in res.tags}) == 1
    # the method on its own (Localizer.locate) gives the pipeline's estimates
    work, _ = prepare(scene)
    src = MemorySource(work)
    ests, _ = get_method("default", **OPTS).locate(src.tags(), src.context())
    by = {e.epc: e for e in ests}
    for t in res.tags:
        assert by[t.epc].x_m == t.x_m and by[t.epc].confidence == t.confidence
    # one pass is what shared_depth_m=0 gives, and the pass makes a difference here
    one = locate_bundle(scene, "default", options={"shared_depth_m": 0})
    assert all("depth" not in t.info for t in one.tags)
    assert [t.x_m for t in one.tags] != [t.x_m for t in res.tags]


def test_progress_counts_the_second_pass(scene):
    ticks: list[int] = []
    locate(scene, "default", options=OPTS, progress=ticks.append)
    once: list[int] = []
    locate(scene, "default", options={"shared_depth_m": 0}, progress=once.append)
    assert sum(once) == len(scene.truth.epc) and sum(ticks) == 2 * sum(once)


def test_a_source_read_twice_keeps_the_first_readings_notes(scene, tmp_path):
    from tagorder.io import write_bundle

    write_bundle(scene, tmp_path / "b", reads_format="csv")
    reads = tmp_path / "b" / "reads.csv"
    lines = reads.read_text().splitlines()
    reads.write_text("\n".join(lines + lines[5:8]) + "\n")  # three duplicate reads
    src1, src2 = open_source(tmp_path / "b"), open_source(tmp_path / "b")
    locate(src1, "default", options={"shared_depth_m": 0})
    two = locate(src2, "default", options=OPTS)
    assert {t.info["depth"] for t in two.tags} <= {"shared", "own"}
    assert any("duplicate" in n for n in src1.notes)
    assert src2.notes == src1.notes
    assert src2.stats.n_rows == src1.stats.n_rows == len(lines) - 1 + 3
    assert src2.stats.duplicates_dropped == src1.stats.duplicates_dropped == 3


def test_combine_keeps_the_first_pass_coherent_and_tests_the_doubled_phase_one():
    # the review's find: the coherent regime's test (item 9) must read every tag's fit over
    # the whole region, so a tag taking the shared placement keeps the first pass's
    # coherent candidate; its doubled-phase candidate passes the same peak test
    loc = DefaultLocalizer(shared_depth_m=ON)
    first = [_est(str(i), 1.0, 0.80) for i in range(6)]
    second = [_est(str(i), 1.0, 0.80) for i in range(6)]
    for f, s in zip(first, second, strict=True):
        f.info["rows"], s.info["rows"] = {"fit": 0.98}, {"fit": 0.96}
    first[0].info["pi_alt"], second[0].info["pi_alt"] = _est("0", 1.0, 0.60), _est("0", 1.0, 0.50)
    first[1].info["pi_alt"], second[1].info["pi_alt"] = _est("1", 1.0, 0.60), _est("1", 1.0, 0.60)
    out = loc.combine_passes(first, second)
    assert all(e is s for e, s in zip(out, second, strict=True))
    assert all(e.info["rows"] == {"fit": 0.98} for e in out)
    assert out[0].info["pi_alt"] is first[0].info["pi_alt"]  # 0.50 < 0.60 - 3 %
    assert out[0].info["pi_alt"].info["depth"] == "own"
    assert out[1].info["pi_alt"] is second[1].info["pi_alt"]
    assert out[1].info["pi_alt"].info["depth"] == "shared"


def test_combine_hands_on_each_tags_own_depth_estimate():
    # item 12's confidence: every tag of a shared-depth survey carries a copy of its
    # first-pass estimate, made before either pass's labels, for the own-depth model
    loc = DefaultLocalizer(shared_depth_m=ON)
    first = [_est(str(i), 1.0 + 0.01 * i, 0.80) for i in range(6)]
    second = [_est(str(i), 1.0, 0.80 if i else 0.5) for i in range(6)]
    for i, e in enumerate(second):
        e.x_m = e.order_key = 0.2 + i
    out = loc.combine_passes(first, second)
    assert out[0] is first[0] and all(o is s for o, s in zip(out[1:], second[1:], strict=True))
    for o, f in zip(out, first, strict=True):
        own = o.info[OWN_DEPTH_KEY]
        assert own is not f and own.x_m == 0.1 and own.y_m == f.y_m
        assert "depth" not in own.info and OWN_DEPTH_KEY not in own.info
    # the whole-survey phase takes them out again (the pipeline hands back the estimates
    # it was given: a second call leaves each tag's first copy)
    again = loc.combine_passes(out, list(out))
    assert all(o.info[OWN_DEPTH_KEY].x_m == 0.1 for o in again)


def _ranked(xs, sigma=0.02):
    return [TagEstimate(epc=f"e{i}", x_m=x, y_m=1.0, z_m=0.4, order_key=x, confidence=0.0,
                        info={"sigma_x_m": sigma}) for i, x in enumerate(xs)]


def test_the_own_depth_model_judges_the_order():
    from tagorder.localize.grouped import order_confidence
    from tagorder.order.confidence import order_probability

    xs = [0.0, 0.03, 0.06, 0.09, 0.12, 0.15]
    plain, same, other = _ranked(xs), _ranked(xs), _ranked(xs)
    order_confidence(plain, spacing_prior=True, error_dof=4)
    # a judging model that agrees changes nothing
    order_confidence(same, spacing_prior=True, error_dof=4,
                     judge_by={e.epc: e for e in _ranked(xs)})
    assert [e.confidence for e in same] == pytest.approx([e.confidence for e in plain])
    # one that puts tags 2 and 3 the other way round: their gap is below 0.5
    alt = _ranked([0.0, 0.03, 0.08, 0.07, 0.12, 0.15])
    order_confidence(other, spacing_prior=True, error_dof=4,
                     judge_by={e.epc: e for e in alt})
    assert other[2].confidence < 0.5 and other[3].confidence < 0.5
    assert other[0].confidence == pytest.approx(plain[0].confidence, rel=0.05)
    # with the flat prior the gap factors are the t law's: check them
    flat = _ranked(xs)
    order_confidence(flat, error_dof=4, judge_by={e.epc: e for e in alt})
    sd = np.array([np.hypot(0.02, 0.02)])

    def p(g):
        return float(order_probability(np.array([g]), sd, None, 4)[0])

    assert flat[2].confidence == pytest.approx(p(0.05) * (1.0 - p(0.01)))
    assert flat[4].confidence == pytest.approx(p(0.05) * p(0.03))
    # a judging model missing a tag is not used
    part = _ranked(xs)
    order_confidence(part, spacing_prior=True, error_dof=4,
                     judge_by={e.epc: e for e in alt[:-1]})
    assert [e.confidence for e in part] == pytest.approx([e.confidence for e in plain])


def test_default_confidence_is_the_own_depth_models(scene):
    # the pipeline's confidences are order_confidence's of the shared order judged by
    # the one-pass estimates put through the same whole-survey phase (here: the
    # one-pass run itself, whose whole-survey phase is the same)
    from tagorder.localize.grouped import order_confidence

    both = locate_bundle(scene, "default").tags
    one = {t.epc: t for t in locate_bundle(scene, "default",
                                           options={"shared_depth_m": 0}).tags}
    again = [TagEstimate(epc=e.epc, x_m=e.x_m, y_m=e.y_m, z_m=e.z_m, order_key=e.order_key,
                         confidence=0.0, info=dict(e.info)) for e in both]
    order_confidence(again, spacing_prior=True, error_dof=4, judge_by=one)
    assert [e.confidence for e in both] == pytest.approx([e.confidence for e in again],
                                                         rel=1e-9)


def test_the_shared_pass_keeps_the_first_coherent_candidates(scene):
    # item 12's pass does not search the coherent placement again for a tag without a
    # band (combine_passes keeps the first pass's); the first pass makes it
    work, _ = prepare(scene)
    src = MemorySource(work)
    ctx = src.context()
    loc = DefaultLocalizer()
    tags = list(src.tags())
    first = [loc._locate_tag(t, ctx) for t in tags]
    assert all("rows" in e.info for e in first)
    ctx2 = loc.second_context(first, ctx)
    assert ctx2.reuse_survey_candidates and not ctx.reuse_survey_candidates
    assert ctx2.depth_held and not ctx.depth_held
    second = [loc._locate_tag(t, ctx2) for t in tags[:3]]
    assert all("rows" not in e.info for e in second)
    out = loc.combine_passes(first[:3], second, ctx2)
    assert all(o.info["rows"] is f.info["rows"] for o, f in zip(out, first[:3], strict=True))
    # a banded tag is searched in its band, its coherent candidate with it
    banded = replace(ctx2, x_windows_m={tags[0].epc: (0.0, 5.0)})
    assert "rows" in loc._locate_tag(tags[0], banded).info


def test_bands_alone_make_no_depth_models(scene):
    # item 13's bands without item 12's pass (a known depth: second_context held no
    # depth): the unbanded tags keep their first estimates, unlabelled, and no tag
    # carries an own-depth copy (nothing for a second whole-survey phase to do)
    loc = DefaultLocalizer()
    first = [_est(str(i), 1.0 + 0.01 * i, 0.80) for i in range(6)]
    banded = _est("0", 1.0, 0.80)
    banded.x_m = banded.order_key = 0.3
    ctx = replace(_ctx(scene), x_windows_m={"0": (0.2, 0.4)}, only_windowed=True)
    out = loc.combine_passes(first, [banded], ctx)
    assert out[0] is banded and out[0].info["read_centre"]["placed"]
    assert all(o is f for o, f in zip(out[1:], first[1:], strict=True))
    assert all("depth" not in o.info and OWN_DEPTH_KEY not in o.info for o in out)
    # with the depth held as well, every tag carries one, the banded tag its band's
    held = replace(ctx, only_windowed=False, reuse_survey_candidates=True, depth_held=True)
    second = [_est(str(i), 1.0, 0.80) for i in range(1, 6)]
    out = loc.combine_passes([_est(str(i), 1.0 + 0.01 * i, 0.80) for i in range(6)],
                             [banded] + second, held)
    assert all(OWN_DEPTH_KEY in o.info for o in out)
    assert out[0].info[OWN_DEPTH_KEY].x_m == 0.3
    # the pipeline's whole-survey phase calls combine_passes again on these; should its
    # second_context then hold no depth (bands alone), each tag keeps its copy
    copies = [o.info[OWN_DEPTH_KEY] for o in out]
    again = loc.combine_passes(out, [out[0]], ctx)
    assert [a.info[OWN_DEPTH_KEY] for a in again] == copies
    assert all(a is o for a, o in zip(again, out, strict=True))
    # it is the depth flag, not the candidates' reuse, that makes the depth models
    reuse_only = replace(held, depth_held=False)
    fresh = _est("0", 1.0, 0.80)
    fresh.x_m = fresh.order_key = 0.3
    out = loc.combine_passes([_est(str(i), 1.0 + 0.01 * i, 0.80) for i in range(6)],
                             [fresh] + [_est(str(i), 1.0, 0.80) for i in range(1, 6)],
                             reuse_only)
    assert all(OWN_DEPTH_KEY not in o.info and "depth" not in o.info for o in out)
