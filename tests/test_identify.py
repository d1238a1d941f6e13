"""etdac identify: graph enumeration, the distance, Table 2 from an event log, the spec rules, end to end."""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from etdac.cli import main
from etdac.identify.distance import ROWS, Distance, Target
from etdac.identify.graphs import all_pairs, connected, connected_graphs
from etdac.identify.spec import identify_from_dict
from etdac.sweep.spec import SweepError

ROOT = Path(__file__).resolve().parents[1]
RINGS = str(ROOT / "scenarios" / "paper-rings.toml")


# -- enumeration -----------------------------------------------------------------
def test_connected_labelled_graphs_follow_the_known_sequence():
    """OEIS A001187 (connected labelled graphs on n nodes): 1, 1, 4, 38, 728."""
    assert [sum(1 for _ in connected_graphs(range(1, n + 1))) for n in range(1, 6)] == [1, 1, 4, 38, 728]


def test_the_38_graphs_on_four_agents_are_distinct_connected_and_count_by_edges():
    graphs = [e for _, e in connected_graphs([1, 2, 3, 4])]
    assert len({frozenset(g) for g in graphs}) == 38 and all(connected([1, 2, 3, 4], g) for g in graphs)
    # by edge count: 16 spanning trees (Cayley: 4^2), 15 with 4 edges (3 four-cycles + 12 triangles with a
    # pendant edge), C(6,5) = 6 with 5, the complete graph
    assert np.bincount([len(g) for g in graphs]).tolist() == [0, 0, 0, 16, 15, 6, 1]
    # every pair is in 144/6 = 24 of them (symmetry), so forcing one edge leaves 24
    assert sum(1 for _ in connected_graphs([1, 2, 3, 4], forced=[(1, 2)])) == 24
    # a superset restricts: on the ring's 4 pairs, the ring and its 4 spanning paths
    ring = [(1, 2), (2, 3), (3, 4), (1, 4)]
    assert sum(1 for _ in connected_graphs([1, 2, 3, 4], sorted(ring))) == 5


# -- the distance ------------------------------------------------------------------
def _target(n=8, seed=1):
    rng = np.random.default_rng(seed)
    return Target(tuple(rng.uniform(300, 1000, n)), tuple(rng.uniform(1e-3, 8e-3, n)), tuple(rng.uniform(1e-3, 5e-3, n)))


def _as_table(t: Target, factor=(1.0, 1.0, 1.0)) -> dict:
    return {r: np.asarray(getattr(t, r)) * f for r, f in zip(ROWS, factor)}


def test_distance_is_zero_on_the_target_and_the_mean_squared_log_ratio_off_it():
    t, d = _target(), Distance((1.0, 1.0, 1.0))
    assert d.combine(d.parts(t, _as_table(t))) == 0.0
    parts = d.parts(t, _as_table(t, (2.0, 1.0, 0.5)))
    assert parts["total"] == pytest.approx(math.log(2) ** 2, rel=1e-12)
    assert parts["min"] == pytest.approx(0.0, abs=1e-28)
    assert d.combine(parts) == pytest.approx(2 * math.log(2) ** 2 / 3, rel=1e-12)


def test_distance_is_symmetric_in_the_log_ratio_and_honours_the_weights():
    t = _target()
    rng = np.random.default_rng(7)
    k = np.exp(rng.normal(0, 0.5, 8))
    up = {r: np.asarray(getattr(t, r)) * k for r in ROWS}
    down = {r: np.asarray(getattr(t, r)) / k for r in ROWS}
    d = Distance((1.0, 1.0, 1.0))
    assert d.parts(t, up)["total"] == pytest.approx(d.parts(t, down)["total"], rel=1e-12)
    assert d.parts(t, up)["total"] == pytest.approx(float(np.mean(np.log(k) ** 2)), rel=1e-12)
    table = _as_table(t, (3.0, 1.5, 1.0))
    only_total, only_min = Distance((1.0, 0.0, 0.0)), Distance((0.0, 2.0, 0.0))
    assert only_total.combine(only_total.parts(t, table)) == pytest.approx(math.log(3) ** 2, rel=1e-12)
    assert only_min.combine(only_min.parts(t, table)) == pytest.approx(math.log(1.5) ** 2, rel=1e-12)
    w = Distance((1.0, 3.0, 0.0))
    assert w.combine(w.parts(t, table)) == pytest.approx((math.log(3) ** 2 + 3 * math.log(1.5) ** 2) / 4, rel=1e-12)
    # a missing min_i makes the min row infinite, and a zero weight ignores it
    table["min"] = table["min"].copy()
    table["min"][2] = np.nan
    assert math.isinf(Distance().combine(Distance().parts(t, table)))
    assert only_total.combine(only_total.parts(t, table)) == pytest.approx(math.log(3) ** 2, rel=1e-12)
    with pytest.raises(ValueError):
        Distance((1.0, -1.0, 1.0))


# -- Table 2 from an event log -------------------------------------------------------
def test_table2_of_an_async_event_log_is_the_verifiers_table2():
    """Over 0.4 s (before the two loops' event times part) total and min agree exactly and low_i (sups over
    |e_i| just before each broadcast and a 1e-3 s grid vs the verifier's Gauss-Lobatto sups) to 0.2 %.

    In the default suite (a few seconds): as a slow test it hid that the jump records had lost the states
    this read (issue 20's jump storage), and every candidate run of the search failed."""
    import dataclasses
    from etdac.identify.table2 import table2_at, table2_from_events
    from etdac.integrators.settings import Backend, Record, SolverSettings
    from etdac.model.scenario import load_scenario
    from etdac.run import run_scenario
    from etdac.verification import verify
    sc = load_scenario(RINGS).with_t_final(0.4)
    s = SolverSettings()
    a = run_scenario(sc, dataclasses.replace(s, backend=Backend.ASYNC).with_recording(Record.EVENTS, sample_dt=1e-3))
    n = run_scenario(sc, dataclasses.replace(s, backend=Backend.NATIVE).with_recording(Record.DENSE))
    rep = verify(n.solution, n.closed_loop)
    t = table2_from_events(a.solution, sc)
    assert list(t.total) == [r.total for r in rep.table2]
    np.testing.assert_allclose(t.min, [r.min for r in rep.table2], rtol=1e-6)
    np.testing.assert_allclose(t.low, [r.low for r in rep.table2], rtol=2e-3)
    # a prefix: the events up to it, and the sups up to it can only be smaller (low larger)
    early, full = table2_at(a.solution, sc, (0.2, 0.4))
    assert all(e <= f for e, f in zip(early.total, full.total)) and all(e >= f for e, f in zip(early.low, full.low))
    assert list(early.total) == [int(np.sum(a.solution.event_times(i) <= 0.2)) for i in range(8)]


# -- the spec ------------------------------------------------------------------------
TINY = {
    "name": "tiny", "base": RINGS,
    "candidates": {"groups": [[1, 2, 3, 4], [5, 6, 7, 8]],
                   "phases": [{"from": 0.0, "extra": [[2, 7], [4, 5]]}, {"from": 0.5, "extra": []}]},
    "unknowns": {"t_final": [0.8, 1.0]},
    "target": {"total": {"values": [10] * 8, "unit": "count"}, "min": {"values": [30] * 8, "unit": "1e-4 s"},
               "low": {"values": [20] * 8, "unit": "1e-4 s"}},
    "seeds": {"rounds": [1, 2], "keep": 0.5},
}


def _with(path, value):
    d = copy.deepcopy(TINY)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return d


def test_the_paper_search_has_1444_candidates_with_the_rings_among_them():
    from etdac.identify.spec import load_identify
    ident = load_identify(ROOT / "scenarios" / "identify-fig2.toml")
    assert len(ident.candidates) == 38 * 38 and len({c.cid for c in ident.candidates}) == 1444
    rings = [c for c in ident.candidates if tuple(c.group_edges) == ident.base_edges]
    assert len(rings) == 1
    c = ident.candidates[5]
    assert set(c.phase_edges[0][1]) - set(c.phase_edges[1][1]) == {(2, 7), (4, 5)}
    assert all(connected(g, e) for g, e in zip(ident.groups, c.group_edges))


TOML_BAD = [
    (("candidates", "groups"), [[1, 2, 3, 9], [5, 6, 7, 8]], "candidates.groups[1][4]", "unknown agent"),
    (("candidates", "force"), [[1, 5]], "candidates.force[1]", "outside the superset"),
    (("target", "total"), {"values": [10] * 7, "unit": "count"}, "target.total.values", "8 values"),
    (("distance",), {"weights": {"min": -1.0}}, "distance.weights.min", "negative"),
    (("candidates", "superset"), [[1, 2], [5, 6], [6, 7], [7, 8]], "candidates", "empty"),
]


@pytest.mark.parametrize("path, value, field, words", TOML_BAD)
def test_a_bad_spec_gives_one_line_naming_the_field_exit_2_and_writes_nothing(tmp_path, capsys, path, value, field,
                                                                             words):
    from etdac.model.toml_write import dumps
    with pytest.raises(SweepError) as exc:
        identify_from_dict(_with(path, value))
    assert field in exc.value.field and words in str(exc.value)
    spec = tmp_path / "bad.toml"
    spec.write_text(dumps(_with(path, value)))
    out = tmp_path / "out"
    assert main(["identify", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and "bad.toml" in err[0]
    assert not out.exists()


# -- end to end -------------------------------------------------------------------------
def test_identify_end_to_end_ranks_the_candidate_that_made_the_target_first(tmp_path, monkeypatch):
    """4 candidates on 1 s: the target is candidate 3's own Table 2 on seed 0, so after round 1 (1 seed) it
    has distance 0 and is kept; after round 2 (2 seeds) its mean distance is half its seed-1 distance.  A
    rerun computes nothing."""
    from etdac.identify.search import RUNS, equivalent_to_best, read_ranking, score
    from etdac.identify.worker import identify_execute
    from etdac.model.toml_write import dumps
    from etdac.sweep.store import read_table
    monkeypatch.setenv("CI", "1")
    ident = identify_from_dict(TINY, max_candidates=4)
    assert len(ident.candidates) == 4
    made = ident.candidates[2]
    row = identify_execute(ident.run(made, 0))
    tab = json.loads(row["table2_json"])["1.0"]
    spec = copy.deepcopy(TINY)
    spec["target"] = {"total": {"values": tab["total_i"], "unit": "count"},
                      "min": {"values": tab["min_i"], "unit": "s"}, "low": {"values": tab["low_i"], "unit": "s"}}
    path = tmp_path / "tiny.toml"
    path.write_text(dumps(spec))
    out = tmp_path / "out"
    assert main(["identify", str(path), "--out", str(out), "--max-candidates", "4", "--workers", "1", "--quiet"]) == 0
    rows = read_ranking(out)
    assert len(rows) == 4 * 2 and (out / "identify-report.pdf").stat().st_size > 0
    summary = json.loads((out / "identify.json").read_text())
    assert [r["candidates"] for r in summary["rounds"]] == [4, 2] and summary["runs"] == 6 and summary["flat_runs"] == 8
    mine = next(r for r in rows if r["candidate_id"] == made.cid and r["t_final"] == 1.0)
    assert mine["seeds_run"] == 2 and mine["seeds"] == [0, 1]
    table = [r for r in read_table(out / RUNS).to_pylist() if r["cid"] == made.cid]
    d1 = score(identify_from_dict(spec, max_candidates=4), [r for r in table if r["seed"] == 1])[(made.cid, 1.0)]["d"][0]
    assert mine["distance"] == pytest.approx(d1 / 2, rel=1e-12, abs=1e-15)
    assert all(r["seeds_run"] == 1 for r in rows if r["candidate_id"] not in {r2["candidate_id"] for r2 in rows
                                                                               if r2["seeds_run"] == 2})
    assert [r["rank"] for r in rows] == list(range(1, 9))
    # the last round's candidates first, each round by mean distance
    assert all((-a["seeds_run"], a["distance"]) <= (-b["seeds_run"], b["distance"]) for a, b in itertools.pairwise(rows))
    assert rows[0]["seeds_run"] == 2 and rows[-1]["seeds_run"] == 1
    assert all(e["seeds_run"] > 1 for e in equivalent_to_best(rows))
    # a rerun: nothing computed, the same ranking
    assert main(["identify", str(path), "--out", str(out), "--max-candidates", "4", "--workers", "1", "--quiet",
                 "--no-report"]) == 0
    again = json.loads((out / "identify.json").read_text())
    assert again["invocations"][-1]["computed"] == 0 and again["invocations"][0]["computed"] == 6
    assert repr(read_ranking(out)) == repr(rows)  # NaN spreads (one seed) compare equal as text


def test_equivalence_is_two_standard_errors_of_the_difference():
    from etdac.identify.search import equivalent_to_best
    rows = [{"candidate_id": "a", "distance": 0.10, "distance_se": 0.03, "seeds_run": 4},
            {"candidate_id": "b", "distance": 0.18, "distance_se": 0.03, "seeds_run": 4},   # 0.08 < 2*0.0424
            {"candidate_id": "c", "distance": 0.19, "distance_se": 0.03, "seeds_run": 4},   # 0.09 > 2*0.0424
            {"candidate_id": "d", "distance": 0.05, "distance_se": None, "seeds_run": 1}]   # one seed: no spread
    assert [r["candidate_id"] for r in equivalent_to_best(rows)] == ["a", "b"]


def test_rejudge_says_whether_a_verdict_is_the_same_on_every_network_that_fits(tmp_path):
    """From cached verdicts (no simulation): the networks whose totals fit are those compared; a verdict that
    differs between two of them is reported as differing, one that differs only on a non-fitting one is not."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from etdac.identify.rejudge import CACHE, _cache_key, rejudge
    ident = identify_from_dict(_with(("target", "total"), {"values": list(range(10, 18)), "unit": "count"}),
                               max_candidates=4)
    p = np.asarray(ident.target.total, dtype=float)
    totals = [p * 1.1, p * 0.9, p[::-1], p[::-1] * 2]          # the first two fit, the last two do not
    rows = [{"candidate_id": c.cid, "rank": k + 1, "distance": 0.1 * (k + 1), "total_mean": list(t),
             "is_base_graph": False} for k, (c, t) in enumerate(zip(ident.candidates, totals))]
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "ranking.parquet")
    verdicts = [("fail", "pass", "fail"), ("fail", "fail", "fail"), ("pass", "pass", "pass"), ("fail", "fail", "fail")]
    (tmp_path / CACHE).mkdir()
    for c, v in zip(ident.candidates, verdicts):
        key = _cache_key(ident.scenario_dict(c, 0, 300.0))
        doc = {"verdicts": dict(zip(("thm1.convergence", "thm1.gain_convergence", "thm2.uniform_over_time"), v)),
               "reasons": {}, "t_end_s": 300.0, "wall_s": 1.0, "cpu_s": 1.0}
        (tmp_path / CACHE / f"{key}.json").write_text(json.dumps(doc))
    doc = rejudge(ident, tmp_path, top=4, cached_only=True)
    assert [r["fits"] for r in doc["rows"]] == [True, True, False, False] and doc["not_run"] == []
    same, differs, same2 = doc["conclusions"]
    assert "same verdict (fail)" in same and "differs" in differs and "same verdict (fail)" in same2
    assert json.loads((tmp_path / "rejudge.json").read_text())["fitting"] == [r["name"] for r in doc["rows"][:2]]
