"""The validated region of the flight parameters: the rule, where it is enforced, and an oscillating set.

That set: every value within its one-at-a-time range, together a limit cycle of about 10 deg
RMS at point a. It must be refused from a ground station, the command line and a parameter file,
and, forced through with ``--allow-unvalidated``, be caught by the loss-of-control watchdog.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from paths import ROOT
from test_gcs_end_to_end import flying  # noqa: F401, F811 - the fixture: sim + autopilot processes and a GCS link

from autopilot.param_region import REGION_FILE, from_unit, region_rules, region_violation, to_unit
from autopilot.params import PARAM_BY_NAME, PARAM_SPECS, ParamTable, schedule_specs
from autopilot.vehicle.param_file import parse_param_text
from tools.cli import main

OSCILLATING_SET = {"PTCH_LAMBDA": 4.1, "PTCH_ST_LAMBDA": 0.069, "PTCH_MU": 0.23, "PTCH_R1_B2": 0.076,
                   "PTCH_R1_GAMMA": 0.0, "PTCH_R2_B0": 0.0, "PTCH_R2_B1": 0.0, "PTCH_R2_B2": 0.0,
                   "PTCH_U_MAX": 0.446, "PTCH_K1_SCALE": 2.4}
PARAM_ARGS = [a for name, v in OSCILLATING_SET.items() for a in ("--param", f"{name}={v:g}")]
REGION_NAMES = sorted({n for rule in region_rules() for n in rule.names})


@pytest.mark.parametrize("name", REGION_NAMES)
def test_normalised_coordinates_are_0_at_the_default_and_1_at_the_range_ends(name):
    spec = PARAM_BY_NAME[name]
    assert to_unit(spec, spec.default) == 0.0
    assert to_unit(spec, spec.hi) == pytest.approx(1.0) and to_unit(spec, spec.lo) == pytest.approx(-1.0)
    for z in (-1.0, -0.5, -0.1, 0.3, 1.0):
        assert to_unit(spec, from_unit(spec, z)) == pytest.approx(z, abs=1e-12)


def test_a_side_with_positive_ends_is_logarithmic():
    spec = PARAM_BY_NAME["PTCH_K1_SCALE"]  # default 1, range [0.77, 2.4]
    assert from_unit(spec, 0.5) == pytest.approx(math.sqrt(2.4))
    assert from_unit(spec, -0.5) == pytest.approx(math.sqrt(0.77))
    zero_end = PARAM_BY_NAME["PTCH_R2_B1"]  # default 0.18, lo 0: linear below the default
    assert from_unit(zero_end, -0.5) == pytest.approx(0.09)


def test_the_defaults_and_every_single_range_end_are_accepted():
    """Weights of at most 1: a range end alone scores at most 1, as its one-at-a-time measurement found it valid."""
    assert region_violation(ParamTable(check_region=False), PARAM_BY_NAME) == ""
    for name in REGION_NAMES:
        spec = PARAM_BY_NAME[name]
        for end in (spec.lo, spec.hi):
            assert ParamTable({name: end})[name] == end


def test_the_rule_file_is_the_one_the_docs_were_measured_with():
    rule = json.loads(REGION_FILE.read_text())
    doc = json.loads((ROOT / "docs" / "param_region.json").read_text())
    assert [(g["group"], g["names"], g["up"], g["down"]) for g in rule["groups"]] == \
        [(g["group"], g["names"], g["up"], g["down"]) for g in doc["groups"]]
    for g in rule["groups"]:
        assert all(0.0 <= w <= 1.0 for w in g["up"] + g["down"])


def test_the_issue_set_is_refused_as_a_combination_naming_why():
    with pytest.raises(ValueError, match="outside the validated region") as err:
        ParamTable(OSCILLATING_SET)
    assert "hybrid 2-sliding law" in str(err.value) and "score" in str(err.value)
    assert any(name in str(err.value) for name in OSCILLATING_SET)
    assert ParamTable(OSCILLATING_SET, check_region=False)["PTCH_K1_SCALE"] == 2.4


def test_a_change_that_would_leave_the_region_is_refused_and_changes_nothing():
    table = ParamTable()
    refused = None
    for name, value in OSCILLATING_SET.items():
        before, version = dict(table), table.version
        try:
            table.set(name, value)
        except ValueError as e:
            refused = (name, str(e))
            assert dict(table) == before and table.version == version
            break
    assert refused is not None and refused[1].startswith(f"{refused[0]} {OSCILLATING_SET[refused[0]]:g}: outside")
    assert "validated region" in refused[1]


@pytest.mark.parametrize("reverse", [False, True])
def test_a_parameter_file_is_judged_whole_whatever_the_order_of_its_lines(reverse):
    lines = [f"{name} {value:g}" for name, value in OSCILLATING_SET.items()]
    text = "\n".join(reversed(lines) if reverse else lines) + "\n"
    with pytest.raises(ValueError, match=r"^bad\.parm: outside the validated region of the hybrid 2-sliding law"):
        parse_param_text(text, "bad.parm")
    assert parse_param_text(text, "bad.parm", check_region=False)["PTCH_MU"] == 0.23
    # A valid combination whose lines, taken one at a time in this order, would pass through no bad state
    # either way: accepted as a whole.
    assert parse_param_text("PTCH_K1_SCALE 2.4\nPTCH_MU 0.06\n") == {"PTCH_K1_SCALE": 2.4, "PTCH_MU": 0.06}


def test_an_airframes_own_pid_ranges_are_not_judged_by_delilahs_region():
    """The T-38 schedule carries PID ranges of its own (per-airframe gains): the PID's rule, measured in
    Delilah's box, does not apply there, though the same corner of Delilah's box is refused."""
    specs = schedule_specs("T38")
    pid = next(rule for rule in region_rules() if rule.group == "pid").names
    own = {n: specs.get(n, PARAM_BY_NAME[n]) for n in pid}
    assert any(own[n] != PARAM_BY_NAME[n] for n in pid)
    corner = {n: own[n].hi for n in pid}
    assert {n: ParamTable(corner, specs)[n] for n in pid} == corner
    with pytest.raises(ValueError, match="outside the validated region of the PID"):
        ParamTable({n: PARAM_BY_NAME[n].hi for n in pid})


def test_a_scheduled_laws_range_an_airframe_narrows_is_still_judged():
    """An airframe file may narrow the hybrid law's ranges within Delilah's: the rule still applies,
    in the coordinates it was measured in."""
    from autopilot.params import airframe_specs

    specs = airframe_specs({"PTCH_K1_SCALE": {"default": 1.0, "lo": 0.9, "hi": 2.4},
                            "PTCH_MU": {"default": 0.05, "lo": 0.02, "hi": 0.23}})
    with pytest.raises(ValueError, match="outside the validated region of the hybrid"):
        ParamTable(OSCILLATING_SET, specs)


def _two_halves_inside() -> tuple[dict[str, float], dict[str, float]]:
    """Two sets of the hybrid law, each inside the region (score 0.7) on parameters of its own, whose
    union scores 1.4: outside."""
    rule = next(rule for rule in region_rules() if rule.group == "hybrid")
    ranked = sorted((w, n) for n, w in zip(rule.names, rule.up, strict=True) if w > 0.0)[::-1]
    halves = [ranked[0::2], ranked[1::2]]
    sets = []
    for half in halves:
        c = 0.7 / sum(w for w, _ in half)
        assert c <= 1.0
        sets.append({n: from_unit(PARAM_BY_NAME[n], c) for _, n in half})
    return sets[0], sets[1]


def test_a_one_at_a_time_load_refused_on_the_way_takes_the_rest_on_a_second_pass():
    """A ground station's parameter load sends one PARAM_SET per line, in file order: from one valid set
    to another, a step may be refused on the way (the mix would be outside), never the last pass's
    steps: the score is a sum of one term per parameter, so once every lowering step has been taken,
    every raising one stays below the target's score."""
    x, y = _two_halves_inside()
    table = ParamTable(x)
    target = {n: PARAM_BY_NAME[n].default for n in x} | y
    refused: list[str] = []
    for name, value in sorted(target.items(), key=lambda kv: kv[0] in x):  # y's raises first
        try:
            table.set(name, value)
        except ValueError as e:
            assert "outside the validated region" in str(e)
            refused.append(name)
    assert refused and set(refused) <= set(y)
    for name in refused:
        table.set(name, target[name])
    assert {n: table[n] for n in target} == pytest.approx(target)


def test_simulate_refuses_the_set_and_flies_it_forced_as_lost_control(capsys, tmp_path):
    assert main(["simulate", "--point", "a", "--runs", "1", *PARAM_ARGS]) == 2
    assert "outside the validated region" in capsys.readouterr().err
    out = tmp_path / "forced.json"
    forced = ["simulate", "--point", "a", "--runs", "2", "--allow-unvalidated", *PARAM_ARGS, "--json", str(out)]
    assert main(forced) == 1  # simulate's exit status when a run loses control
    assert json.loads(out.read_text())["diverged_runs"] == 2


def test_the_autopilot_refuses_to_start_on_the_set_from_the_command_line_or_a_file(tmp_path, capsys):
    assert main(["autopilot", "--sim", "udpout:127.0.0.1:9", *PARAM_ARGS]) == 2
    assert "outside the validated region" in capsys.readouterr().err
    store = tmp_path / "store.parm"
    store.write_text("".join(f"{n} {v:g}\n" for n, v in OSCILLATING_SET.items()))
    assert main(["autopilot", "--sim", "udpout:127.0.0.1:9", "--params", str(store)]) == 2
    assert f"{store}: outside the validated region of the hybrid" in capsys.readouterr().err


def test_every_parameter_spec_the_rule_names_exists_once():
    names = [n for rule in region_rules() for n in rule.names]
    assert len(names) == len(set(names)) and set(names) <= {p.name for p in PARAM_SPECS}


def test_forced_through_the_set_trips_lost_control_in_flight_within_3_s_of_the_oscillation(tmp_path):
    """The flight computer over UDP in lockstep, the set forced through with the WD_* defaults: the
    oscillation starts when the true error first passes WD_RMS_MAX (5 deg; smaller, it cannot be told
    from the twisting law's chattering in a 30 ft/s gust, docs/watchdog.md), and LOST_CONTROL follows
    within 3 s, on the oscillation rule or the error bound."""
    from loop_harness import fly

    from autopilot.core.scenario import Scenario

    texts: list[tuple[float | None, str]] = []
    run = fly(tmp_path, params=ParamTable(OSCILLATING_SET, check_region=False), scenario=Scenario(duration_s=12.0),
              texts=texts)
    trips = [(t, text) for t, text in texts if text.startswith("mode LOST_CONTROL")]
    assert len(trips) == 1 and run.fc.vehicle.counters.get("mode_lost_control") == 1
    t, e = run.log["time_s"], run.log["theta_rad"] - run.log["theta_c_rad"]
    start_s = float(t[(t >= 2.0) & (abs(e) > PARAM_BY_NAME["WD_RMS_MAX"].default)][0])
    assert 0.0 < trips[0][0] - start_s <= 3.0, (start_s, trips)


@pytest.mark.system
def test_a_ground_station_cannot_set_the_combination_on_a_real_flight_over_udp(flying):  # noqa: F811
    """PARAM_SET one value at a time from a pymavlink ground station, the autopilot and simulator as
    processes: the step that would leave the region is refused (echoed unchanged, STATUSTEXT why), and
    the flight goes on ENGAGED with its tracking unchanged."""
    from test_gcs_end_to_end import _wait

    from autopilot.vehicle.modes import Mode, custom_mode
    from autopilot.wire.link import MAVLINK

    gcs, _ = flying
    _wait(gcs, "HEARTBEAT", 10, lambda m: m.get_srcSystem() == 1 and m.custom_mode == custom_mode(Mode.ENGAGED))
    refused, texts = [], []
    for name, value in OSCILLATING_SET.items():
        gcs.send(gcs.mav.param_set_encode(1, 1, name.encode(), value, MAVLINK.MAV_PARAM_TYPE_REAL32))
        echo = None
        deadline = time.monotonic() + 5.0
        while echo is None and time.monotonic() < deadline:
            gcs.wait(0.05)
            for m in gcs.recv_all():
                if m.get_type() == "PARAM_VALUE" and m.param_id == name:
                    echo = m
                elif m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
        assert echo is not None
        if not math.isclose(echo.param_value, value, rel_tol=1e-6, abs_tol=1e-9):
            refused.append(name)
            assert echo.param_value == pytest.approx(PARAM_BY_NAME[name].default, rel=1e-6)
    assert refused
    assert any("PARAM_SET rejected" in t for t in texts)
    hb = _wait(gcs, "HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1)
    assert hb.custom_mode == custom_mode(Mode.ENGAGED)


def test_simulate_flies_a_parameter_file_as_the_same_values_from_the_command_line(tmp_path, capsys):
    """`simulate --params FILE` (MAVProxy's format) flies what --param flies; --param overrides the file;
    the file and the overrides are judged as one combination; a missing file is an error, not defaults."""
    store = tmp_path / "set.parm"
    store.write_text("# a param save\nPTCH_K1_SCALE 2.4\nPTCH_MU 0.06\n")
    outs = {}
    for name, args in {"file": ["--params", str(store)],
                       "flags": ["--param", "PTCH_K1_SCALE=2.4", "--param", "PTCH_MU=0.06"],
                       "fixed": ["--params", str(store), "--param", "PTCH_K1_SCALE=1"],
                       "defaults": ["--param", "PTCH_MU=0.06"]}.items():
        out = tmp_path / f"{name}.json"
        assert main(["simulate", "--point", "a", "--runs", "2", *args, "--json", str(out)]) == 0
        outs[name] = json.loads(out.read_text())["metrics"]
    assert outs["file"] == outs["flags"] and outs["fixed"] == outs["defaults"]
    assert outs["file"] != outs["defaults"]
    bad = tmp_path / "bad.parm"
    bad.write_text("".join(f"{n} {v:g}\n" for n, v in OSCILLATING_SET.items()))
    capsys.readouterr()
    assert main(["simulate", "--point", "a", "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"--params {bad}: outside the validated region" in err and "--allow-unvalidated" in err
    assert main(["simulate", "--point", "a", "--params", str(tmp_path / "none.parm")]) == 2
    assert "no such parameter file" in capsys.readouterr().err
