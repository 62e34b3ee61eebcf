"""The shipped parameter sets (``--params tuned-hybrid``): named files every command takes, never written."""

from __future__ import annotations

import json

import pytest

from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.params import PARAM_BY_NAME, ParamTable, schedule_specs
from autopilot.vehicle.param_file import PARAM_SETS_DIR, flight_params, read_param_file, shipped_set, shipped_sets
from tools.cli import main
from tools.tune import tuned_names


def test_a_tuned_set_ships_for_each_law_tuned_and_lies_in_the_validated_region():
    assert {"tuned-hybrid", "tuned-pid"} <= set(shipped_sets())
    for law in ("hybrid", "pid"):
        values = read_param_file(PARAM_SETS_DIR / f"tuned-{law}.parm")
        assert values and set(values) <= set(tuned_names(law))  # only the law's own group, defaults left out
        assert all(values[n] != PARAM_BY_NAME[n].default for n in values)
        ParamTable(values)  # raises outside the validated region


def test_the_t38_has_its_own_tuned_sets_chosen_by_its_schedule():
    from tools.tune import airframe_specs

    specs = airframe_specs("T38")
    assert {"tuned-hybrid", "tuned-pid"} <= set(shipped_sets("T38"))
    for law in ("hybrid", "pid"):
        own = read_param_file(PARAM_SETS_DIR / "T38" / f"tuned-{law}.parm", specs)
        assert own and set(own) <= set(tuned_names(law))
        ParamTable(own, specs=specs)
        assert flight_params(f"tuned-{law}", None, schedule_specs("T38"), "T38")[1] == own
    assert shipped_sets("my-airframe.json") == ()  # a schedule of one's own has no shipped sets


def test_a_name_reads_the_shipped_set_and_a_file_of_that_name_here_wins(tmp_path, monkeypatch):
    table, stored = flight_params("tuned-hybrid", None, PARAM_BY_NAME, PAPER_SCHEDULE.name)
    assert stored == read_param_file(PARAM_SETS_DIR / "tuned-hybrid.parm")
    assert all(table[n] == v for n, v in stored.items())
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tuned-hybrid").write_text("PTCH_MU 0.06\n")
    assert shipped_set("tuned-hybrid") is None
    assert flight_params("tuned-hybrid", None, PARAM_BY_NAME, PAPER_SCHEDULE.name)[1] == {"PTCH_MU": 0.06}


def test_an_unknown_name_is_refused_naming_the_shipped_sets():
    with pytest.raises(ValueError, match="nor a set shipped for schedule levant2000 .*tuned-hybrid"):
        flight_params("tuned-hybird", None, PARAM_BY_NAME, PAPER_SCHEDULE.name)


def test_simulate_flies_a_shipped_set_and_the_param_overrides_it(tmp_path):
    base, tuned, fixed = (tmp_path / f"{n}.json" for n in ("base", "tuned", "fixed"))
    common = ["simulate", "--point", "a", "--runs", "2", "--duration", "6"]
    assert main([*common, "--json", str(base)]) == 0
    assert main([*common, "--params", "tuned-hybrid", "--json", str(tuned)]) == 0
    k1 = read_param_file(PARAM_SETS_DIR / "tuned-hybrid.parm").get("PTCH_K1_SCALE", 1.0)
    assert main([*common, "--params", "tuned-hybrid", "--param", f"PTCH_K1_SCALE={k1}", "--json", str(fixed)]) == 0
    rms = [json.loads(p.read_text())["metrics"]["rms_error_deg"]["mean"] for p in (base, tuned, fixed)]
    assert rms[1] != rms[0]  # the set changes the flight
    assert rms[2] == rms[1]  # an override to the set's own value changes nothing


@pytest.mark.system
def test_demo_flies_a_shipped_set_from_a_copy_in_its_folder(tmp_path):
    out = tmp_path / "demo"
    shipped = (PARAM_SETS_DIR / "tuned-hybrid.parm").read_bytes()
    assert main(["demo", "--params", "tuned-hybrid", "--param", "PTCH_MU=0.06", "--duration", "6",
                 "--out", str(out)]) == 0
    store = read_param_file(out / "params.parm")
    assert store["PTCH_MU"] == 0.06
    assert all(store[n] == v for n, v in read_param_file(PARAM_SETS_DIR / "tuned-hybrid.parm").items()
               if n != "PTCH_MU")
    assert f"parameters: {len(store)} read from {out / 'params.parm'}" in (out / "autopilot.log").read_text()
    assert (PARAM_SETS_DIR / "tuned-hybrid.parm").read_bytes() == shipped


def test_a_file_named_like_a_shipped_set_is_named_by_its_path_in_the_results(tmp_path):
    from tools.cli.options import controllers

    own = tmp_path / "tuned-hybrid.parm"
    own.write_text("PTCH_MU 0.06\n")
    shipped, mine = controllers(f"hybrid@tuned-hybrid,hybrid@{own}")
    assert shipped.name == "hybrid@tuned-hybrid" and mine.name == f"hybrid@{own}"
    assert dict(mine.params) == {"PTCH_MU": 0.06}


def test_a_shipped_name_without_a_t38_set_is_refused_for_the_t38_family(tmp_path, monkeypatch):
    from autopilot.vehicle import param_file
    from tools.campaign import check_t38_sets
    from tools.campaign_grid import FAMILY_BY_NAME, cells
    from tools.cli.options import controllers

    (tmp_path / "only-delilah.parm").write_text("PTCH_MU 0.06\n")
    monkeypatch.setattr(param_file, "PARAM_SETS_DIR", tmp_path)
    flown = controllers("hybrid@only-delilah")
    delilah = cells([FAMILY_BY_NAME["bias"]], flown, 1, 0, ("a",), {"bias": ("nominal",)})
    check_t38_sets(flown, delilah)  # no T-38 family in the grid: nothing to refuse
    t38 = cells([FAMILY_BY_NAME["jsbsim"]], flown, 1, 0, None, {"jsbsim": ("nominal",)})
    with pytest.raises(ValueError, match="no set only-delilah ships for the T38"):
        check_t38_sets(flown, t38)


def test_the_autopilot_refuses_a_mistyped_set_name_instead_of_starting_a_new_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"tuned-hybird: neither a file nor a set shipped.*\./tuned-hybird or"):
        flight_params("tuned-hybird", None, PARAM_BY_NAME, PAPER_SCHEDULE.name, must_exist=False)
    assert not (tmp_path / "tuned-hybird").exists()
    assert flight_params("new.parm", None, PARAM_BY_NAME, PAPER_SCHEDULE.name, must_exist=False)[1] == {}
    with pytest.raises(ValueError, match="an empty name"):
        flight_params("", None, PARAM_BY_NAME, PAPER_SCHEDULE.name, must_exist=False)
