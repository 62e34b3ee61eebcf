"""Parameters on the wire (types, the bytewise encoding, the integer cast of a REAL32 set), ground-station
metadata files, and the parameter file kept across restarts.

What the ground stations expect was read from their sources: MAVProxy's
``modules/mavproxy_param.py`` (a set counts as done when the echoed value is within 1e-5 of the
one sent, else "Failed to set NAME to V (invalid returned value W)" after three tries) and
``modules/lib/param_help.py`` (how ``param help`` walks the XML), pymavlink's ``mavparm``
(``param save``/``param load``), ArduPilot's ``AP_Param::set_float`` (the integer cast), the MAVLink
``component_metadata/parameter.schema.json`` and QGroundControl's ``CompInfoParam::setJson``.
"""

from __future__ import annotations

import io
import json
import struct
import threading
import time
from contextlib import redirect_stdout

import numpy as np
import pytest
from lxml import objectify
from pymavlink import mavparm
from test_gcs_link import DEADLINE_S, Rig

from autopilot.core.scenario import Scenario
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.param_region import from_unit, region_rules
from autopilot.params import PARAM_BY_NAME, PARAM_SPECS, ParamTable, whole_number
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.vehicle.param_file import (
    HEADER,
    ParamStore,
    format_param_file,
    parse_param_text,
    read_param_file,
    write_param_file,
)
from autopilot.vehicle.state import VehicleState
from autopilot.wire.link import MAVLINK as M
from autopilot.wire.link import Link
from tools import cli
from tools.params_doc import parameters_qgc_json, parameters_xml, table_specs

INTEGERS = [p.name for p in PARAM_SPECS if p.integer]


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def f32(x: float) -> float:
    return float(np.float32(x))


# --- types and values on the wire -----------------------------------------------------------

def bytes_of(x: float) -> int:
    """The int32 whose bytes a float field carries (PARAM_ENCODE_BYTEWISE)."""
    return struct.unpack("<i", struct.pack("<f", x))[0]


def test_integer_parameters_travel_as_int32_with_the_integers_bytes(rig):
    assert {"FS_TIMEOUT_MS", "FS_RECOVER_N", "WD_ENABLE", "WD_ALLOW_MS", "WD_TIME_MS"} <= set(INTEGERS)
    rig.send(rig.client.mav.param_request_list_encode(1, 1))
    values = {v.param_id: v for v in rig.wait_for("PARAM_VALUE", len(PARAM_SPECS))}
    assert set(values) == set(PARAM_BY_NAME)
    for name, v in values.items():
        spec = PARAM_BY_NAME[name]
        expected = M.MAV_PARAM_TYPE_INT32 if spec.integer else M.MAV_PARAM_TYPE_REAL32
        assert v.param_type == expected, name
        # PARAM_ENCODE_BYTEWISE: an INT32's float field holds the integer's bytes (100 -> 1.4e-43).
        assert (bytes_of(v.param_value) if spec.integer else v.param_value) == f32(spec.default), name
    assert bytes_of(values["FS_TIMEOUT_MS"].param_value) == 100
    assert values["FS_TIMEOUT_MS"].param_value == struct.unpack("<f", (100).to_bytes(4, "little"))[0]


def test_every_integer_range_passes_bytewise_exactly():
    """Beyond +/-2^22 some integers' bytes are signalling NaNs, which a Python float quiets."""
    from autopilot.gcs.params import BYTEWISE_SAFE, int_to_wire, wire_to_int
    for spec in PARAM_SPECS:
        if spec.integer:
            assert -BYTEWISE_SAFE < spec.lo <= spec.hi < BYTEWISE_SAFE, spec.name
    for v in (0, 1, -1, 5000, BYTEWISE_SAFE - 1, 1 - BYTEWISE_SAFE):
        assert wire_to_int(int_to_wire(v), M.MAV_PARAM_TYPE_INT32) == v
    with pytest.raises(ValueError, match="2\\^22"):
        int_to_wire(-5_000_000)


def test_int32_param_set_is_read_bytewise_and_echoed_so(rig):
    """MAVSDK and QGroundControl with a generic autopilot: set 150 as INT32 bytes, read it back the same."""
    rig.send(rig.client.mav.param_set_encode(1, 1, b"FS_TIMEOUT_MS", struct.unpack("<f", struct.pack("<i", 150))[0],
                                             M.MAV_PARAM_TYPE_INT32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert (echo.param_id, bytes_of(echo.param_value), echo.param_type) == ("FS_TIMEOUT_MS", 150,
                                                                           M.MAV_PARAM_TYPE_INT32)
    assert rig.params["FS_TIMEOUT_MS"] == 150.0 and not rig.of("STATUSTEXT")
    # A UINT8 set (a client that picks the smallest type) is read from its first byte.
    rig.received.clear()
    rig.send(rig.client.mav.param_set_encode(1, 1, b"WD_ENABLE", struct.unpack("<f", struct.pack("<I", 0))[0],
                                             M.MAV_PARAM_TYPE_UINT8))
    assert bytes_of(rig.wait_for("PARAM_VALUE")[0].param_value) == 0 and rig.params["WD_ENABLE"] == 0.0


def test_param_set_of_150_4_on_an_integer_parameter_stores_150_and_says_why(rig):
    """MAVProxy sends every PARAM_SET typed REAL32 with the value itself: an integer parameter keeps
    the whole number, as ArduPilot casts it, and a STATUSTEXT says so."""
    rig.send(rig.client.mav.param_set_encode(1, 1, b"FS_TIMEOUT_MS", 150.4, M.MAV_PARAM_TYPE_REAL32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert (echo.param_id, bytes_of(echo.param_value), echo.param_type) == ("FS_TIMEOUT_MS", 150,
                                                                           M.MAV_PARAM_TYPE_INT32)
    assert rig.params["FS_TIMEOUT_MS"] == 150.0
    notes = [t.text for t in rig.of("STATUSTEXT")]
    assert any("whole number" in t and "150.4" in t for t in notes), notes
    rig.received.clear()
    rig.send(rig.client.mav.param_set_encode(1, 1, b"FS_TIMEOUT_MS", 250.0, M.MAV_PARAM_TYPE_REAL32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert bytes_of(echo.param_value) == 250 and rig.params["FS_TIMEOUT_MS"] == 250.0
    assert not rig.of("STATUSTEXT")


def test_param_set_of_an_integer_parameter_out_of_range_after_the_cast_is_refused(rig):
    rig.send(rig.client.mav.param_set_encode(1, 1, b"WD_ENABLE", 1.7, M.MAV_PARAM_TYPE_REAL32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert (bytes_of(echo.param_value), rig.params["WD_ENABLE"]) == (1, 1.0)  # 1.7 -> 1: accepted, unchanged
    rig.send(rig.client.mav.param_set_encode(1, 1, b"WD_ENABLE", 2.2, M.MAV_PARAM_TYPE_REAL32))
    assert rig.pump(lambda: rig.vehicle.counters.get("gcs_param_rejected") == 1)
    assert rig.params["WD_ENABLE"] == 1.0


@pytest.mark.parametrize("sent, stored", [(150.4, 150.0), (150.5, 150.0), (150.99, 151.0), (149.999, 150.0),
                                          (0.995, 1.0), (-2.5, -2.0), (-0.996, -1.0), (7.0, 7.0)])
def test_whole_number_is_arduPilots_cast(sent, stored):
    assert whole_number(sent) == stored


def test_whole_number_validation_names_the_parameter_for_garbage():
    table = ParamTable()
    with pytest.raises(ValueError, match="FS_RECOVER_N"):
        table.set("FS_RECOVER_N", "lots")
    with pytest.raises(ValueError, match="FS_RECOVER_N"):
        table.set("FS_RECOVER_N", float("nan"))


# --- metadata files -------------------------------------------------------------------------

def mavproxy_help_tree(xml: bytes) -> dict:
    """MAVProxy's ``ParamHelp.param_help_tree`` as it reads a file (lxml.objectify): the first vehicle
    element's params, named VEHICLE:NAME, and every library element's params."""
    tree = objectify.fromstring(xml)
    htree = {}
    for p in tree.vehicles.parameters.param:
        htree[p.get("name").split(":")[1]] = p
    for lib in tree.libraries.parameters:
        for p in lib.param:
            htree[p.get("name")] = p
    return htree


@pytest.mark.system
def test_xml_as_mavproxy_param_help_reads_it_has_every_parameter_with_range_and_units():
    xml = parameters_xml().encode()
    htree = mavproxy_help_tree(xml)
    assert set(htree) == set(PARAM_BY_NAME)
    for name, help_ in htree.items():
        spec = PARAM_BY_NAME[name]
        assert help_.get("humanName") == spec.title
        assert help_.get("documentation").startswith(spec.description)
        fields = {f.get("name"): str(f) for f in help_.field}
        lo, hi = (float(x) for x in fields["Range"].split())
        assert (lo, hi) == (spec.lo, spec.hi), name
        assert fields.get("Units", "") == spec.unit, name
    # param help PTCH_LAMBDA prints "PTCH_LAMBDA: <humanName>", the documentation, then the fields.
    lam = htree["PTCH_LAMBDA"]
    assert "Lambda" in lam.get("documentation")
    assert {f.get("name"): str(f) for f in lam.field} == {"Range": "4.1 10", "Units": "1/s"}
    # Values come from a param's first child element (MAVProxy's get_Values_from_help).
    values = htree["WD_ENABLE"].getchildren()[0].getchildren()
    assert [(v.get("code"), str(v)) for v in values] == [("0", "Disabled"), ("1", "Enabled")]


@pytest.mark.system
def test_xml_vehicle_element_is_named_as_mavproxy_names_a_fixed_wing():
    tree = objectify.fromstring(parameters_xml().encode())
    assert tree.vehicles.parameters.get("name") == "ArduPlane"
    assert {lib.get("name") for lib in tree.libraries.parameters} == {"DIFF_", "FS_", "PID_", "WD_"}


SCHEMA_KEYS = {"name", "type", "shortDesc", "longDesc", "units", "default", "decimalPlaces", "min", "max",
               "increment", "rebootRequired", "group", "category", "volatile", "values", "bitmask"}
"""The properties component_metadata/parameter.schema.json allows an entry (additionalProperties false)."""


def test_qgc_json_parses_and_matches_the_table():
    doc = json.loads(parameters_qgc_json())
    assert set(doc) == {"version", "parameters"} and doc["version"] == 1  # QGC's CompInfoParam: 1 only
    entries = {e["name"]: e for e in doc["parameters"]}
    assert list(entries) == [p.name for p in PARAM_SPECS]
    for name, e in entries.items():
        spec = PARAM_BY_NAME[name]
        assert set(e) <= SCHEMA_KEYS, name
        assert e["type"] == ("Int32" if spec.integer else "Float")
        assert (e["default"], e["min"], e["max"]) == (spec.default, spec.lo, spec.hi)
        assert (e["units"], e["shortDesc"], e["longDesc"]) == (spec.unit, spec.title, spec.description)
        assert e["group"] and e["category"] in ("Standard", "Advanced")
        if spec.integer:
            assert all(isinstance(e[k], int) for k in ("default", "min", "max")) and e["decimalPlaces"] == 0
    assert entries["PID_RATE_D"]["decimalPlaces"] >= 5  # shows 0.00083
    assert entries["WD_ENABLE"]["values"] == [{"value": 0, "description": "Disabled"},
                                              {"value": 1, "description": "Enabled"}]


def test_params_command_writes_both_files(tmp_path, capsys):
    xml, js = tmp_path / "pitchloop.xml", tmp_path / "pitchloop.json"
    assert cli.main(["params", "--xml", str(xml), "--qgc-json", str(js)]) == 0
    assert xml.read_text() == parameters_xml() and js.read_text() == parameters_qgc_json()
    assert capsys.readouterr().out == ""


# --- the parameter file ---------------------------------------------------------------------

@pytest.mark.system
def test_mavproxy_param_save_output_loads(tmp_path):
    """A file pymavlink's MAVParmDict.save writes (what MAVProxy's `param save` is) from the values
    a vehicle sends (float32) reads back as the table's values."""
    saved = mavparm.MAVParmDict()
    for p in PARAM_SPECS:
        saved[p.name] = f32(p.default)
    path = tmp_path / "saved.parm"
    with redirect_stdout(io.StringIO()):
        saved.save(str(path), "*")
    assert read_param_file(path) == {p.name: p.default for p in PARAM_SPECS}


def test_our_file_loads_in_mavparm_and_round_trips(tmp_path):
    table = ParamTable({"PTCH_LAMBDA": 8.25, "FS_RECOVER_N": 40, "PID_RATE_D": 0.00125})
    path = tmp_path / "pitchloop.parm"
    write_param_file(path, table)
    assert "FS_RECOVER_N     40\n" in path.read_text() and path.read_text().startswith(HEADER + "\n")
    assert read_param_file(path) == dict(table)
    theirs = mavparm.MAVParmDict()
    with redirect_stdout(io.StringIO()):
        assert theirs.load(str(path))
    assert dict(theirs) == dict(table)
    assert [f.name for f in tmp_path.iterdir()] == ["pitchloop.parm"]  # no temporary left behind
    assert path.stat().st_mode & 0o777 == 0o644
    path.chmod(0o640)
    write_param_file(path, table)
    assert path.stat().st_mode & 0o777 == 0o640


def test_param_file_reads_comments_commas_case_and_hex():
    text = "# header\n\nptch_lambda 8  # a comment\nFS_RECOVER_N,0x20\nPTCH_MU\t0.06\n"
    assert parse_param_text(text) == {"PTCH_LAMBDA": 8.0, "FS_RECOVER_N": 32.0, "PTCH_MU": 0.06}


@pytest.mark.parametrize("text, line, why", [
    ("PTCH_LAMBDA 8\nPTCH_M", 2, "expected NAME VALUE"),  # truncated mid-line
    ("PTCH_LAMBDA 8\nPTCH_MU 0.05 0.06\n", 2, "expected NAME VALUE"),
    ("\x00\x13garbage\xff here\n", 1, "unknown parameter"),
    ("PTCH_LAMBDA 8\n\nNO_SUCH_PARAM 1\n", 3, "unknown parameter 'NO_SUCH_PARAM'"),
    ("PTCH_LAMBDA 1000\n", 1, r"PTCH_LAMBDA must be in \[4.1, 10\] 1/s"),
    ("PTCH_LAMBDA nan\n", 1, "PTCH_LAMBDA must be in"),
    ("PTCH_LAMBDA eight\n", 1, "PTCH_LAMBDA must be a number"),
])
def test_bad_param_file_line_stops_the_load_naming_the_line(text, line, why):
    with pytest.raises(ValueError, match=rf"^store.parm:{line}: .*{why}"):
        parse_param_text(text, "store.parm")


def test_autopilot_refuses_to_start_on_a_bad_params_file(tmp_path, capsys):
    path = tmp_path / "bad.parm"
    path.write_text("PTCH_LAMBDA 7\nFS_TIMEOUT_MS 9999999\n")
    assert cli.main(["autopilot", "--params", str(path)]) == 2  # before any link is opened
    err = capsys.readouterr().err
    assert f"{path}:2: FS_TIMEOUT_MS must be in [20, 5000] ms" in err
    with pytest.raises(ValueError, match="not a text parameter file"):
        (tmp_path / "bin.parm").write_bytes(b"\xff\xfe\x00\x81")
        read_param_file(tmp_path / "bin.parm")


def test_missing_param_file_is_an_empty_store(tmp_path):
    assert read_param_file(tmp_path / "none.parm") == {}


def test_a_failed_save_is_reported_retried_and_does_not_raise(tmp_path):
    table = ParamTable()
    logged: list[tuple[str, str]] = []
    store = ParamStore(tmp_path / "gone" / "p.parm", table, lambda severity, text: logged.append((severity, text)))

    def sync(now_s: float) -> bool:
        """A poll that hands a write over, the writer's time, and the poll that takes its result."""
        store.sync(now_s)
        assert store.settle()
        return store.sync(now_s)

    table.set("PTCH_LAMBDA", 8.0)
    assert sync(0.0) is False and logged[0][0] == "error" and "NOT stored" in logged[0][1]
    assert sync(0.5) is False and store.failures == 1  # a retry waits SAVE_RETRY_S
    assert sync(1.0) is False and store.failures == 2 and len(logged) == 1  # retried, not said again
    table.set("PTCH_LAMBDA", 8.5)
    assert sync(1.1) is False and len(logged) == 2  # a new change is tried at once, and said
    (tmp_path / "gone").mkdir()
    assert sync(2.2) is True and logged[-1][0] == "notice" and "stored" in logged[-1][1]
    assert read_param_file(tmp_path / "gone" / "p.parm")["PTCH_LAMBDA"] == 8.5
    assert sync(3.0) is False  # nothing new to save
    store.close()


class Vehicle:
    """A FlightComputer whose parameters live in ``path``, with one ground station on loopback UDP."""

    def __init__(self, path) -> None:
        self.params = ParamTable(read_param_file(path))
        self.rig = Rig(params=self.params)
        self.sim = Link("udpin:127.0.0.1:0", 1, 1)
        self.fc = FlightComputer(self.sim, PitchLoop(self.params), Scenario(), self.params, [self.rig.gs],
                                 self.rig.vehicle, log=lambda text: None, param_store=ParamStore(path, self.params))

    def set(self, name: str, value: float) -> None:
        before = len(self.rig.of("PARAM_VALUE"))
        self.rig.send(self.rig.client.mav.param_set_encode(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
        deadline = time.monotonic() + DEADLINE_S
        while len(self.rig.of("PARAM_VALUE")) == before and time.monotonic() < deadline:
            self.fc.poll(0.005)
            self.rig.received += self.rig.client.recv_all()
        assert len(self.rig.of("PARAM_VALUE")) > before

    def close(self) -> None:
        self.fc.param_store.close()  # as `pitchloop autopilot` does at exit
        self.rig.close()
        self.sim.close()


def test_parameters_persist_across_two_flight_computers(tmp_path):
    path = tmp_path / "pitchloop.parm"
    first = Vehicle(path)
    try:
        first.set("PTCH_LAMBDA", 8.5)
        first.set("FS_TIMEOUT_MS", 150.4)
        first.set("PTCH_MU", 99.0)  # refused: not saved, not changed
    finally:
        first.close()
    assert first.fc.param_store.saves in (1, 2)  # two changes: two writes, or one if the second came during the first
    second = Vehicle(path)
    try:
        assert (second.params["PTCH_LAMBDA"], second.params["FS_TIMEOUT_MS"], second.params["PTCH_MU"]) == (
            8.5, 150.0, 0.05)
        second.rig.send(second.rig.client.mav.param_request_read_encode(1, 1, b"PTCH_LAMBDA", -1))
        deadline = time.monotonic() + DEADLINE_S
        while not second.rig.of("PARAM_VALUE") and time.monotonic() < deadline:
            second.fc.poll(0.005)
            second.rig.received += second.rig.client.recv_all()
        assert second.rig.of("PARAM_VALUE")[0].param_value == 8.5
    finally:
        second.close()


@pytest.mark.system
def test_mavproxy_param_load_of_a_full_file_sets_every_parameter(tmp_path):
    """pymavlink's MAVParmDict.load(file, mav=...) is MAVProxy's `param load`: a PARAM_SET a line,
    each waiting for its PARAM_VALUE. A file of every parameter loads without a timeout, and the
    vehicle's file then holds them: mid-range values, but for the flight parameters the validated
    region judges together, which move a twentieth of the way to their upper ends (all of them at
    once inside the region)."""
    judged = {n for rule in region_rules() for n in rule.names}
    wanted = {p.name: round(from_unit(p, 0.05), 6) if p.name in judged else
              whole_number((p.lo + p.hi) / 2) if p.integer else round((p.lo + p.hi) / 2, 6) for p in PARAM_SPECS}
    src = tmp_path / "all.parm"
    src.write_text(format_param_file(wanted, lambda n: PARAM_BY_NAME[n].integer))
    store = tmp_path / "vehicle.parm"
    v = Vehicle(store)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: v.fc.run(stop.is_set), daemon=True)
    thread.start()
    out = io.StringIO()
    try:
        with redirect_stdout(out):
            assert mavparm.MAVParmDict().load(str(src), "*", mav=v.rig.client.conn, check=False)
    finally:
        stop.set()
        thread.join(5.0)
        v.close()
    assert "timeout" not in out.getvalue() and f"Loaded {len(PARAM_SPECS)} parameters" in out.getvalue()
    assert dict(v.params) == pytest.approx(wanted, rel=1e-6)
    assert read_param_file(store) == dict(v.params)


@pytest.mark.system
def test_metadata_for_a_schedule_carries_its_airframes_ranges(tmp_path):
    specs = {p.name: p for p in table_specs("T38")}
    assert specs["PID_RATE_P"] != PARAM_BY_NAME["PID_RATE_P"]  # the T-38's PID ranges, not Delilah's
    js = tmp_path / "t38.json"
    assert cli.main(["params", "--schedule", "T38", "--qgc-json", str(js)]) == 0
    entry = next(e for e in json.loads(js.read_text())["parameters"] if e["name"] == "PID_RATE_P")
    assert (entry["default"], entry["min"], entry["max"]) == (specs["PID_RATE_P"].default, specs["PID_RATE_P"].lo,
                                                               specs["PID_RATE_P"].hi)
    htree = mavproxy_help_tree(parameters_xml(list(specs.values())).encode())
    assert str(htree["PID_RATE_P"].field) == f"{specs['PID_RATE_P'].lo:g} {specs['PID_RATE_P'].hi:g}"


def test_a_parameter_set_on_one_ground_station_link_is_announced_on_the_others_once():
    """QGroundControl on one --gcs link, MAVProxy on another: a change made by one is sent to the other
    (ArduPilot and PX4 send it on every channel), and the setter hears its echo once, not twice."""
    params = ParamTable()
    vehicle = VehicleState(sensors_healthy=True)
    a, b = Rig(params=params, vehicle=vehicle), Rig(params=params, vehicle=vehicle)

    def values(rig: Rig, name: str) -> list[float]:
        return [m.param_value for m in rig.received
                if m.get_type() == "PARAM_VALUE" and m.param_id == name]

    try:
        a.send(a.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 6.5, M.MAV_PARAM_TYPE_REAL32))
        assert a.pump(lambda: values(a, "PTCH_LAMBDA"), publish=True)
        assert b.pump(lambda: values(b, "PTCH_LAMBDA"), publish=True)
        a.pump(lambda: False, timeout_s=0.3, publish=True)
        b.pump(lambda: False, timeout_s=0.3, publish=True)
        assert values(a, "PTCH_LAMBDA") == values(b, "PTCH_LAMBDA") == [6.5]
        assert vehicle.counters["gcs_param_announced"] == 1
    finally:
        a.close()
        b.close()
