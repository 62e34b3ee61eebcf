"""A parameter store that tells the truth: a failed save is said to every ground station, a file cut
short or damaged is refused at start with its line, and nothing is read from what is not a file.

Real files in ``tmp_path``; the directory a save cannot write to is ``/sys`` (sysfs refuses new files,
to root too); the ground station is the loopback-UDP ``Vehicle`` of ``test_params_wire``.
"""

from __future__ import annotations

import time

import pytest
from test_gcs_link import DEADLINE_S
from test_params_wire import Vehicle

from autopilot.params import ParamTable
from autopilot.vehicle.param_file import (
    HEADER,
    MAX_FILE_BYTES,
    ParamStore,
    format_param_file,
    parse_param_text,
    read_param_file,
)
from tools import cli

UNWRITABLE = "/sys"


def _texts(vehicle: Vehicle) -> list[str]:
    return [m.text for m in vehicle.rig.of("STATUSTEXT")]


def test_a_value_set_into_an_unwritable_store_is_in_force_and_said_not_stored(tmp_path):
    v = Vehicle(tmp_path / "first.parm")
    try:
        v.fc.param_store = ParamStore(f"{UNWRITABLE}/pitchloop.parm", v.params, v.fc.say)
        v.set("PTCH_LAMBDA", 8.5)
        deadline = time.monotonic() + DEADLINE_S
        while not any("NOT stored" in t for t in _texts(v)) and time.monotonic() < deadline:
            v.fc.poll(0.005)
            v.rig.received += v.rig.client.recv_all()
        assert v.params["PTCH_LAMBDA"] == 8.5 and v.rig.of("PARAM_VALUE")[-1].param_value == 8.5
        said = [m for m in v.rig.of("STATUSTEXT") if "NOT stored" in m.text]
        assert said and said[0].severity <= 3  # MAV_SEVERITY_ERROR or worse
    finally:
        v.close()


def _written(tmp_path):
    path = tmp_path / "store.parm"
    path.write_text(format_param_file({"PTCH_LAMBDA": 8.25, "PTCH_MU": 0.06, "FS_RECOVER_N": 40},
                                      lambda n: n == "FS_RECOVER_N"))
    return path


def test_a_file_written_here_says_it_is_whole_and_reads_back(tmp_path):
    path = _written(tmp_path)
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER and lines[-1].startswith("# end: 3 parameters, crc32 ")
    assert read_param_file(path) == {"PTCH_LAMBDA": 8.25, "PTCH_MU": 0.06, "FS_RECOVER_N": 40.0}


def test_a_value_cut_short_is_refused_at_start_with_its_line(tmp_path, capsys):
    path = _written(tmp_path)
    text = path.read_text()
    path.write_text(text[: text.index("8.25") + 1])  # "PTCH_LAMBDA 8": a whole, valid-looking value
    assert cli.main(["autopilot", "--params", str(path)]) == 2
    assert f"{path}:2: the file breaks off here" in capsys.readouterr().err


@pytest.mark.parametrize("edit, why", [
    (lambda t: t.replace("8.25", "8.26"), r":5: damaged: the end line says 3 parameters"),
    (lambda t: t.replace("PTCH_MU          0.06\n", ""), r":4: damaged: the end line says 3 parameters"),
    (lambda t: t[:30], r":1: the file breaks off inside its first line"),
])
def test_a_damaged_file_is_refused_naming_the_line(tmp_path, edit, why):
    path = _written(tmp_path)
    path.write_text(edit(path.read_text()))
    with pytest.raises(ValueError, match=why):
        read_param_file(path)


def test_files_from_elsewhere_need_no_end_line():
    """MAVProxy's `param save` and hand-written files: read line by line, as before."""
    assert parse_param_text("PTCH_LAMBDA 8\n# a note\nPTCH_MU 0.06\n") == {"PTCH_LAMBDA": 8.0, "PTCH_MU": 0.06}
    legacy = "# pitchloop parameters (NAME VALUE; MAVProxy's param save/load format)\nPTCH_LAMBDA 8\n"
    assert parse_param_text(legacy) == {"PTCH_LAMBDA": 8.0}


def test_what_is_not_a_small_regular_file_is_refused_before_it_is_read(tmp_path):
    with pytest.raises(ValueError, match="not a regular file"):
        read_param_file("/dev/zero")
    with pytest.raises(ValueError, match="not a regular file"):
        read_param_file(tmp_path)
    big = tmp_path / "big.parm"
    big.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    with pytest.raises(ValueError, match="more than a parameter file's"):
        read_param_file(big)


def test_temporary_files_of_killed_saves_are_removed_when_the_store_opens(tmp_path):
    path = tmp_path / "store.parm"
    for i in range(3):
        (tmp_path / f".store.parm.{i}abc.tmp").write_text("PTCH_LAMBDA 8\n")
    other = tmp_path / ".other.parm.x.tmp"
    other.write_text("")
    store = ParamStore(path, ParamTable(), lambda severity, text: None)
    assert store.removed_temporaries == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.parm.x.tmp"]


def test_closing_the_store_reports_the_failure_of_its_last_write():
    """At exit the store writes what changed and waits: a change made while a write was in flight is
    written by close, and its failure is said like any other (the writer's last result was dropped)."""
    table = ParamTable()
    said: list[tuple[str, str]] = []
    store = ParamStore(f"{UNWRITABLE}/pitchloop.parm", table, lambda severity, text: said.append((severity, text)))
    table.set("PTCH_LAMBDA", 8.0)
    store.sync(0.0)  # handed to the writer
    table.set("PTCH_LAMBDA", 8.5)  # while it writes
    store.close()
    # v1 fails, v2 fails and is tried once more at close (its retry is due at once): 3 failures, each
    # version said once, whatever the writer's speed (it was 2 or 3 as the writer won the race or not)
    assert store.failures == 3 and [s for s, _ in said] == ["error", "error"]
    assert all("NOT stored" in text for _, text in said)
