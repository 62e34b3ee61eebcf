"""The shipped parameter sets (``--params tuned-hybrid``): named files every command takes, never written."""

from __future__ import annotations

import json

import pytest

from autopilot.param_file import PARAM_SETS_DIR, flight_params, read_param_file, shipped_set, shipped_sets
from autopilot.params import PARAM_BY_NAME, ParamTable
from autopilot.scheduler import PAPER_SCHEDULE
from tools.cli import main
from tools.tune import tuned_names


def test_a_tuned_set_ships_for_each_law_tuned_and_lies_in_the_validated_region():
    assert {"tuned-hybrid", "tuned-pid"} <= set(shipped_sets())
    for law in ("hybrid", "pid"):
        values = read_param_file(PARAM_SETS_DIR / f"tuned-{law}.parm")
        assert values and set(values) <= set(tuned_names(law))  # only the law's own group, defaults left out
        assert all(values[n] != PARAM_BY_NAME[n].default for n in values)
        ParamTable(values)  # raises outside the validated region


def test_a_name_reads_the_shipped_set_and_a_file_of_that_name_here_wins(tmp_path, monkeypatch):
    table, stored = flight_params("tuned-hybrid", None, PARAM_BY_NAME, PAPER_SCHEDULE.name)
    assert stored == read_param_file(PARAM_SETS_DIR / "tuned-hybrid.parm")
    assert all(table[n] == v for n, v in stored.items())
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tuned-hybrid").write_text("PTCH_MU 0.06\n")
    assert shipped_set("tuned-hybrid") is None
    assert flight_params("tuned-hybrid", None, PARAM_BY_NAME, PAPER_SCHEDULE.name)[1] == {"PTCH_MU": 0.06}


def test_an_unknown_name_is_refused_naming_the_shipped_sets():
    with pytest.raises(ValueError, match="no such parameter file, nor a set shipped for schedule levant2000 .*tuned-hybrid"):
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
