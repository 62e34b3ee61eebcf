"""pitchloop tune: one procedure for every law, on the campaign's engine."""

from __future__ import annotations

import json

import numpy as np
import pytest

from autopilot.params import PARAM_BY_NAME, ParamTable
from autopilot.vehicle.param_file import read_param_file
from tools.cli import main
from tools.tune import check_population, read_objective, region_map, tuned_names, tuned_runs, values_of
from tools.tuning_report import held_out_front, pareto_front, region_place, write_tuning_doc

QUICK = {"format": "pitchloop-objective-1", "families": {"gust": 1.0}, "reversal_weight": 0.01,
         "train": {"points": ["a"], "seeds": [1], "runs": 2}, "test": {"points": ["b"], "seeds": [2], "runs": 2}}


@pytest.mark.system
def test_a_quick_tune_on_a_local_cluster_writes_a_valid_set_no_worse_than_the_defaults_and_resumes(tmp_path):
    """Two generations of a population of 14 (the hybrid law's 14 parameters) on a real LocalCluster:
    every set tried is inside the validated region, the defaults are the first set flown, so the best
    costs at most theirs; the file is one --params takes; a rerun takes every cell from the cache."""
    obj = tmp_path / "quick.json"
    obj.write_text(json.dumps(QUICK))
    argv = ["tune", "--law", "hybrid", "--objective", str(obj), "--population", "14", "--maxiter", "1",
            "--no-test", "--out", str(tmp_path / "out"), "--workers", "2"]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "out" / "hybrid" / "tune.json").read_text())
    assert doc["evaluations"] == 28 and len(doc["history"]) == 28 and doc["flown_cells"] > 0
    assert doc["search"]["optimizer"] == "CMA-ES" and doc["search"]["generations"] == 2
    assert [h["generation"] for h in doc["history"]] == [0] * 14 + [1] * 14
    defaults = doc["history"][0]  # CMA-ES starts at the defaults, and flies them first
    assert defaults["values"] == {}
    assert min(h["cost"] for h in doc["history"] if h["values"] == doc["best"]) == doc["best_cost"]
    assert doc["best_cost"] <= defaults["cost"]
    for h in doc["history"]:
        ParamTable(h["values"])  # every set tried is inside the validated region
    best = read_param_file(tmp_path / "out" / "hybrid" / "tuned-hybrid.parm")
    assert best == doc["best"] and ParamTable(best)
    assert main(argv) == 0
    assert json.loads((tmp_path / "out" / "hybrid" / "tune.json").read_text())["flown_cells"] == 0

    # docs/tuning.md's parts, in process: the front flown on the test point and seeds, then the page
    front = held_out_front(doc, tmp_path / "out" / "hybrid", None)
    assert front[0]["values"] == doc["best"] and front[1]["values"] == {}
    assert all(r["rms_ratio"].keys() == {"gust"} for r in front)
    page = write_tuning_doc({"hybrid": doc}, {"hybrid": front}, None, "pitchloop tune --doc", tmp_path / "docs")
    text = page.read_text()
    assert (tmp_path / "docs" / "figures" / "tuning_pareto.png").stat().st_size > 10_000
    assert "- Test: b; seeds [2]" in text and "No campaign of the tuned sets yet" in text
    score, terms = region_place("hybrid", doc["best"])
    assert score <= 1.0 + 1e-4 and f"Region score {score:.3f}" in text


def test_a_population_too_small_for_cma_es_is_refused_with_the_reason():
    check_population(4)
    with pytest.raises(ValueError, match="--population 3: CMA-ES needs at least 4"):
        check_population(3)


def test_the_region_map_takes_the_whole_box_into_the_region_and_keeps_the_defaults():
    names = tuned_names("hybrid")
    to_region = region_map(names)
    assert np.array_equal(to_region(np.zeros(len(names))), np.zeros(len(names)))
    rng = np.random.default_rng(0)
    for u in 2.0 * rng.random((200, len(names))) - 1.0:
        z = to_region(u)
        assert np.all(np.abs(z) <= 1.0) and np.all(np.sign(z) == np.sign(u))
        ParamTable(values_of(names, z))


@pytest.mark.parametrize(("change", "message"), [
    ({"families": {"jsbsim": 1.0}}, "not a family of the delilah campaign"),
    ({"families": {"gust": -1.0}}, "positive number"),
    ({"test": {"seeds": [1], "runs": 2}}, "must not be training seeds"),
    ({"format": "other"}, "not a pitchloop-objective-1 file"),
    ({"train": {"points": ["a"], "seeds": [1], "runs": 10**9}}, r"an integer in 1\.\.1000"),
    ({"test": {"seeds": [2], "runs": 0}}, r"an integer in 1\.\.1000"),
])
def test_a_bad_objective_file_is_refused_with_the_reason(tmp_path, change, message):
    obj = tmp_path / "bad.json"
    obj.write_text(json.dumps({**QUICK, **change}))
    with pytest.raises(ValueError, match=message):
        read_objective(obj)


def test_the_shipped_objective_is_valid_and_names_every_delilah_family():
    from tools.campaign_grid import FAMILIES
    from tools.tune import OBJECTIVE_FILE

    obj = read_objective(OBJECTIVE_FILE)
    families = {name.partition(":")[0] for name in obj["families"]}
    assert families == {f.name for f in FAMILIES if f.plant == "delilah"} | {"nominal"}
    assert "servo:stop x4" in obj["families"]  # the first tuned set lost control there: a term of its own


def test_the_objective_flies_each_family_at_its_harshest_level_and_the_nominal_scenario_once(tmp_path):
    from tools.campaign_grid import FAMILY_BY_NAME, Flown
    from tools.tune import Evaluator

    obj = {**QUICK, "families": {"nominal": 2.0, "gust": 1.0, "delay": 1.0}}
    ev = Evaluator("hybrid", obj, tmp_path, None, ("a", "b"), [1], 2)
    grid = ev._grid([Flown("hybrid")])
    terms = {(ev.term({"family": c.family, "level": c.level.label}), c.level.label, c.controller) for c in grid}
    harsh = {f: FAMILY_BY_NAME[f].harsh_level.label for f in ("gust", "delay")}
    assert terms == {(t, lv, who) for who in ("reference", "hybrid")
                     for t, lv in (("nominal", "nominal"), ("gust", harsh["gust"]), ("delay", harsh["delay"]))}
    assert len(grid) == 3 * 2 * 2  # three terms x two controllers x two points


def test_the_pareto_front_keeps_exactly_the_sets_no_other_beats_on_both_error_and_reversals():
    rng = np.random.default_rng(1)
    history = [{"values": {}, "cost": 1.0, "rms_ratio": {"gust": float(e)}, "rev_per_s": float(r)}
               for e, r in rng.random((60, 2))]
    history.append({"values": {}, "cost": 2e6, "rms_ratio": {"gust": 0.0}, "rev_per_s": 0.0})  # lost a run
    front = pareto_front(history, {"gust": 1.0})
    kept = history[:-1]

    def beaten(h):
        return any(o["rms_ratio"]["gust"] <= h["rms_ratio"]["gust"] and o["rev_per_s"] <= h["rev_per_s"]
                   and o is not h for o in kept)
    assert front and all(not beaten(h) for h in front)
    assert all(beaten(h) for h in kept if not any(h is f for f in front))


def test_the_t38_objective_flies_its_own_family_at_its_training_points_in_the_t38_ranges(tmp_path):
    from autopilot.param_region import judged
    from tools.campaign_grid import Flown, jsbsim_points, point_spec
    from tools.tune import AIRFRAMES, Evaluator, airframe_specs, read_objective, run_name

    obj = read_objective(AIRFRAMES["T38"][2])
    ev = Evaluator("pid", obj, tmp_path, None, tuple(obj["train"]["points"]), [1], 1)
    grid = ev._grid([Flown("pid")])
    chosen = [point_spec(p) for p in jsbsim_points() if p.id in obj["train"]["points"]]
    assert len(chosen) == 4 and {str(c.point) for c in grid} == {str(p) for p in chosen}
    assert {(c.family, c.level.label) for c in grid} == {("jsbsim", "nominal"), ("jsbsim", "moderate turbulence"),
                                                          ("jsbsim", "30 ft/s over 0.5 s")}
    assert run_name("pid", "T38") == "T38-pid" and run_name("pid", "delilah") == "pid"
    # the T-38's PID ranges are its own: the region does not judge them; the sliding law's it does
    specs = airframe_specs("T38")
    assert not judged(tuned_names("pid"), specs, PARAM_BY_NAME)
    assert judged(tuned_names("hybrid"), specs, PARAM_BY_NAME)
    assert specs["PID_RATE_P"].hi > 4.0  # the T-38's range, not Delilah's 0.32


def test_a_t38_objective_with_a_delilah_family_or_point_is_refused(tmp_path):
    from tools.tune import AIRFRAMES

    base = json.loads(AIRFRAMES["T38"][2].read_text())
    for change, message in (({"families": {"gust": 1.0}}, "not a family of the T38 campaign"),
                            ({"families": {"jsbsim:severe": 1.0}}, "jsbsim has no level 'severe'"),
                            ({"train": {"points": ["a"], "seeds": [1], "runs": 1}}, "train point 'a'")):
        path = tmp_path / "bad.json"
        path.write_text(json.dumps({**base, **change}))
        with pytest.raises(ValueError, match=message):
            read_objective(path)


def test_the_verdict_counts_families_by_mean_rms_and_says_why_the_pid_wins_one():
    from tools.tuning_report import _why_lost, family_verdict

    def row(fam, level, point, c, rms, rev=10.0, lost=0):
        return {"family": fam, "level": level, "series": "", "point": point, "controller": c, "rms_mean": rms,
                "rev_per_s": rev, "diverged": lost}
    a, b = "hybrid@tuned-hybrid", "pid@tuned-pid"
    rows = [row("gust", "nominal", p, a, 0.02) for p in ("x", "y")] + \
        [row("gust", "g", p, a, 0.20) for p in ("x", "y")] + \
        [row("gust", "nominal", p, b, 0.03) for p in ("x", "y")] + \
        [row("gust", "g", p, b, 0.10, lost=1) for p in ("x", "y")] + \
        [row("bias", "nominal", p, a, 0.02, rev=8.0) for p in ("x", "y")] + \
        [row("bias", "nominal", p, b, 0.03, rev=12.0) for p in ("x", "y")]
    campaign = {"rows": rows, "families": [{"name": "gust", "title": "Gust"}, {"name": "bias", "title": "Bias"}]}
    lines, pid_wins = family_verdict(campaign, a, b)
    text = "\n".join(lines)
    assert pid_wins == ["gust"]  # 0.11 mean against 0.065, though the hybrid wins the nominal cells
    assert "| Gust | 0.110 | 0.0650 | tuned PID | 2 / 2 |" in text and "lost tuned hybrid / tuned PID" in text
    assert "**tuned hybrid has the lower mean RMS e in 1 of 2 families**; runs lost tuned hybrid 0, tuned PID 2" in text
    front = [{"cost": 0.9, "rev_per_s": 10.0, "rms_ratio": {"gust": r}} for r in (0.6, 1.0, 0.5)]
    docs = {"hybrid": {"law": "hybrid", "objective": {"families": {"gust": 1.0}}},
            "pid": {"law": "pid", "objective": {"families": {"gust": 1.0}}}}
    why = "\n".join(_why_lost(pid_wins, {"hybrid": front, "pid": [{"cost": 0.8, "rms_ratio": {"gust": 0.4}}]}, docs))
    assert "front set 1, 0.500 x the reference" in why and "no set on the hybrid law's front reaches" in why


def test_the_verdict_says_whether_the_search_flew_a_cell_where_the_tuned_set_loses_runs():
    from tools.tuning_report import family_verdict

    a, b = "hybrid@tuned-hybrid", "pid@tuned-pid"
    rows = [{"family": "servo", "level": "stop x4", "series": "stop", "point": p, "controller": c, "rms_mean": 0.1,
             "rev_per_s": 9.0, "diverged": 3 if c == a else 0, "runs": 20} for p in ("a", "b") for c in (a, b)]
    campaign = {"rows": rows, "families": [{"name": "servo", "title": "Servo faults"}]}
    objective = {"families": {"servo:stop x4": 1.0}, "train": {"points": ["a"], "seeds": [1], "runs": 4}}
    text = "\n".join(family_verdict(campaign, a, b, (objective,))[0])
    assert "servo / stop x4 at a (3 of 20: a cell the search flew (on its own seeds))" in text
    assert "servo / stop x4 at b (3 of 20: a level the search flew, not at this point)" in text
    other = {"families": {"servo": 1.0}, "train": {"points": ["a"], "seeds": [1], "runs": 4}}
    assert "a level the search never flew" in "\n".join(family_verdict(campaign, a, b, (other,))[0])


def test_cells_a_worker_could_not_fly_stop_the_search_instead_of_scoring_the_candidate_as_lost():
    """A worker that died or runs other code (the source edited during a tune) yields "worker:" error
    records: scored, they made every candidate look as if it lost all its runs, and a reference cell's
    error ended the tune in a bare KeyError. The search stops with the reason; a rerun resumes."""
    from tools.tune import REFERENCE, CellsNotFlownError, _check_flown

    def row(controller: str, error: str = "") -> dict:
        return {"controller": controller, "family": "jsbsim", "level": "nominal", "point": "", "seed": 1,
                "error": error, "rms_mean": None if error else 0.01}

    _check_flown([row(REFERENCE.label), row("candidate 0"), row("candidate 1", "JsbsimError: cannot trim")])
    worker = "worker: RuntimeError: its code (fingerprint 0123456789ab) is not this client's (ba9876543210)"
    with pytest.raises(CellsNotFlownError, match="1 cells not flown .*fingerprint.*run the same command again"):
        _check_flown([row(REFERENCE.label), row("candidate 0", worker)])
    with pytest.raises(CellsNotFlownError, match="the reference .* failed in 1 cells .*cannot trim"):
        _check_flown([row(REFERENCE.label, "JsbsimError: cannot trim"), row("candidate 0")])


def test_the_doc_refuses_runs_of_an_older_search_or_of_another_budget(tmp_path):
    run = {"aircraft": "delilah", "objective": QUICK, "search": {"optimizer": "CMA-ES", "population": 12,
                                                                 "maxiter": 9, "seed": 0}}
    for law, doc in (("hybrid", run), ("pid", {**run, "search": {**run["search"], "population": 24}})):
        (tmp_path / law).mkdir()
        (tmp_path / law / "tune.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="were not tuned with the same objective and budget"):
        tuned_runs(tmp_path, ("hybrid", "pid"))
    (tmp_path / "pid" / "tune.json").write_text(json.dumps(run))
    assert set(tuned_runs(tmp_path, ("hybrid", "pid"))) == {"hybrid", "pid"}
    older = {k: v for k, v in run.items() if k != "search"} | {"de": {"population": 24, "maxiter": 4, "seed": 0}}
    (tmp_path / "pid" / "tune.json").write_text(json.dumps(older))
    with pytest.raises(ValueError, match="pid in .* were tuned by an older pitchloop"):
        tuned_runs(tmp_path, ("hybrid", "pid"))
