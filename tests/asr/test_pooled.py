"""Pooled paired tests (vbcli.asr.pooled) against known answers."""

import itertools

import numpy as np
import pytest

from vbcli.asr.evaluate import ScoreFile
from vbcli.asr.pooled import Stratum, pooled_markdown, pooled_rows, pooled_test, pooled_tests
from vbcli.asr.report import build_report, pooled_csv
from vbcli.asr.stats import mapsswe, paired_bootstrap
from vbcli.errors import ScoreError
from vbcli.experiment import PAPER_VERDICTS, pooled_summary, verdict


def score(path, system, condition, ids, errors, n):
    errors, n = np.asarray(errors, np.int64), np.asarray(n, np.int64)
    return ScoreFile(path, system, condition, 100.0 * errors.sum() / n.sum(), tuple(ids), errors, n,
                     0.0, 100.0, True)


def exact_prob_b_better(strata):
    """P(pooled WER_B < WER_A) over every equally likely stratified resample, enumerated."""
    per_stratum = []
    for ea, eb, n in strata:
        k = len(n)
        per_stratum.append([(sum(ea[i] for i in c), sum(eb[i] for i in c), sum(n[i] for i in c))
                            for c in itertools.product(range(k), repeat=k)])
    better = total = 0
    for combo in itertools.product(*per_stratum):
        sa, sb = sum(c[0] for c in combo), sum(c[1] for c in combo)
        better += sb < sa
        total += 1
    return better / total


def test_stratified_bootstrap_matches_the_enumerated_distribution():
    strata = [([3, 0], [1, 2], [5, 4]), ([2, 4, 1], [3, 1, 1], [6, 7, 3])]
    exact = exact_prob_b_better(strata)
    assert 0.2 < exact < 0.9  # neither side certain: the check below can fail
    ea = np.concatenate([s[0] for s in strata])
    eb = np.concatenate([s[1] for s in strata])
    n = np.concatenate([s[2] for s in strata])
    res = paired_bootstrap(ea, eb, n, resamples=20000, seed=3, strata=[2, 3])
    sigma = np.sqrt(exact * (1 - exact) / 20000)
    assert abs(res.prob_b_better - exact) < 4 * sigma
    # the same draws without strata are another distribution (the strata's shares vary)
    plain = paired_bootstrap(ea, eb, n, resamples=20000, seed=3)
    assert abs(plain.prob_b_better - exact) > 4 * sigma


def test_stratification_removes_the_variance_of_the_cells_shares():
    # cell 1: B fixes 3 of 10 errors in every utterance; cell 2: B adds 2 in every one.
    ea = np.array([5] * 5 + [2] * 5)
    eb = np.array([2] * 5 + [4] * 5)
    n = np.full(10, 10)
    strat = paired_bootstrap(ea, eb, n, resamples=2000, seed=1, strata=[5, 5])
    # every stratified resample keeps 5 utterances of each cell: delta = (5 * -3 + 5 * 2) / 100 = -5 points
    assert strat.prob_b_better == 1.0
    assert strat.delta_low == pytest.approx(-5.0) and strat.delta_high == pytest.approx(-5.0)
    plain = paired_bootstrap(ea, eb, n, resamples=2000, seed=1)
    assert plain.prob_b_better < 0.9
    assert plain.delta_high - plain.delta_low > 10.0


def test_one_stratum_is_the_plain_bootstrap_draw_for_draw():
    rng = np.random.default_rng(4)
    n = rng.integers(3, 12, 37)
    ea, eb = rng.binomial(n, 0.4), rng.binomial(n, 0.35)
    assert paired_bootstrap(ea, eb, n, seed=9, strata=[37]) == paired_bootstrap(ea, eb, n, seed=9)
    with pytest.raises(ValueError, match="do not add up"):
        paired_bootstrap(ea, eb, n, seed=9, strata=[30, 5])


def _cells(rng):
    """Two SNR groups x NST-1/VbST-1 x three methods, the same utterances in every cell."""
    cells = {}
    for group in ("snr5", "snr20"):
        n = rng.integers(4, 14, 12)
        for cond in ("NST-1", "VbST-1"):
            ids = [f"slt-{cond.replace('-', '')}-{i:04d}" for i in range(12)]
            for method, rate in (("beamformit", 0.6), ("ds-aoi", 0.45), ("mvdr-aoi", 0.4)):
                rate -= 0.1 if cond.startswith("VbST") else 0.0
                rate -= 0.3 if group == "snr20" else 0.0
                cells[(group, cond, method)] = score(f"results/{group}/{cond}/scores/{method}.json", method, cond,
                                                     ids, rng.binomial(n, rate), n)
    return cells


def test_pooled_tests_pool_every_cell_and_pair_servo_by_position():
    cells = _cells(np.random.default_rng(8))
    tests = {t.name: t for t in pooled_tests(cells, resamples=500, seed=2)}
    ds = tests["ds-aoi vs beamformit"]
    assert ds.kind == "method" and len(ds.strata) == 4
    a = np.concatenate([cells[(g, c, "beamformit")].errors for g in ("snr5", "snr20") for c in ("NST-1", "VbST-1")])
    b = np.concatenate([cells[(g, c, "ds-aoi")].errors for g in ("snr5", "snr20") for c in ("NST-1", "VbST-1")])
    n = np.concatenate([cells[(g, c, "ds-aoi")].n for g in ("snr5", "snr20") for c in ("NST-1", "VbST-1")])
    assert ds.words == int(n.sum()) and ds.utterances == 48
    assert ds.wer_a == pytest.approx(100 * a.sum() / n.sum())
    assert ds.mapsswe.p_value == pytest.approx(mapsswe(a, b).p_value)
    assert "mvdr-aoi vs ds-aoi" in tests and "beamformit-aoi vs beamformit" not in tests  # not scored
    servo = tests["VbST servo (ds-aoi) vs NST fixed head (ds-aoi)"]
    assert servo.kind == "servo" and servo.strata == ("snr5/1", "snr20/1")
    fixed = np.concatenate([cells[(g, "NST-1", "ds-aoi")].errors for g in ("snr5", "snr20")])
    moved = np.concatenate([cells[(g, "VbST-1", "ds-aoi")].errors for g in ("snr5", "snr20")])
    assert servo.mapsswe.statistic == pytest.approx(mapsswe(fixed, moved).statistic)
    # a wrong pairing (the utterances shuffled in one cell) changes the test: the position matters
    shuffled = dict(cells)
    f = cells[("snr5", "VbST-1", "ds-aoi")]
    shuffled[("snr5", "VbST-1", "ds-aoi")] = score(f.path, f.system, f.condition, f.ids, f.errors[::-1], f.n[::-1])
    with pytest.raises(ScoreError, match="differ in length"):
        pooled_tests(shuffled, resamples=200)


def test_report_over_two_snrs_qualifies_its_cells_and_pools_them(tmp_path):
    cells = _cells(np.random.default_rng(8))
    rep = build_report(list(cells.values()), resamples=300, seed=0)
    assert rep.conditions == ("snr5/NST-1", "snr5/VbST-1", "snr20/NST-1", "snr20/VbST-1")
    names = [t.name for t in rep.pooled]
    assert names[:2] == ["ds-aoi vs beamformit", "mvdr-aoi vs ds-aoi"]
    direct = pooled_test("method", "beamformit", "ds-aoi",
                         [Stratum(f"{g}/{c}", cells[(g, c, "beamformit")], cells[(g, c, "ds-aoi")])
                          for g in ("snr5", "snr20") for c in ("NST-1", "VbST-1")], resamples=300, seed=0)
    assert rep.pooled[0] == direct
    text = pooled_csv(rep.pooled)
    assert text.splitlines()[0].startswith("test,kind,baseline,system,cells,strata,utterances,words")
    assert len(text.splitlines()) == 1 + len(rep.pooled)


def test_verdicts_say_whether_the_paper_agrees():
    row = {"kind": "method", "baseline": "beamformit", "system": "ds-aoi", "cells": "16", "utterances": "960",
           "words": "8000", "wer_a_percent": "50", "wer_b_percent": "45", "rel_change_percent": "-10",
           "prob_b_better": "0.999", "delta_low_points": "-7.5", "delta_high_points": "-2.25", "p_bootstrap": "0.002",
           "p_mapsswe": "0.001"}
    paper, found = verdict(row)
    assert paper.startswith("D&S+AOI better") and found == "agrees (significant)"
    assert verdict({**row, "p_mapsswe": "0.2"})[1] == "same direction, not significant"
    assert verdict({**row, "rel_change_percent": "+4", "p_mapsswe": "0.01"})[1] == "disagrees (significant)"
    assert verdict({**row, "rel_change_percent": "+4", "p_mapsswe": "0.3"})[1] == "does not agree (not better, not significant)"
    assert verdict({**row, "baseline": "ds-aoi", "system": "mvdr-aoi"}) == ("not in the paper",
                                                                            "B better, significant")
    assert verdict({**row, "kind": "servo", "baseline": "NST fixed head (ref)", "system": "VbST servo (ref)",
                    "p_mapsswe": "0.3"}) == (PAPER_VERDICTS[("servo",)], "same direction, not significant")
    md = pooled_summary([row, {**row, "system": "mvdr-aoi", "baseline": "ds-aoi", "rel_change_percent": "",
                                "p_mapsswe": "0.2"}], "every condition and SNR")
    assert ("| `ds-aoi` vs `beamformit` | 16 | 960 | 8000 | 50.0 | 45.0 | -10.0* | 0.999 | [-7.50, -2.25] | 0.002 | "
            f"0.001 | {paper} | agrees (significant) |") in md.splitlines()
    assert ("| `mvdr-aoi` vs `ds-aoi` | 16 | 960 | 8000 | 50.0 | 45.0 | n/a | 0.999 | [-7.50, -2.25] | 0.002 | "
            "0.2 | not in the paper | no difference, not significant |") in md.splitlines()
    assert pooled_summary([], "x") == "No pooled test in the pooled.csv given.\n"


def test_the_summary_shows_the_reports_pooled_table_with_the_verdicts():
    tests = pooled_tests(_cells(np.random.default_rng(8)), resamples=200, seed=1)
    rows = pooled_rows(tests)
    report = pooled_markdown(tests, "every cell").splitlines()
    summary = pooled_summary(rows, "every cell").splitlines()
    assert len(tests) >= 3 and len(summary) == len(report) == 4 + len(tests)
    assert summary[0].startswith(report[0]) and "MAPSSWE p < 0.05" in summary[0]
    assert summary[2:4] == [report[2] + " paper | this run |", report[3] + "---|---|"]
    for shown, with_verdict, row in zip(report[4:], summary[4:], rows, strict=True):
        assert with_verdict == f"{shown} {' | '.join(verdict(row))} |"
