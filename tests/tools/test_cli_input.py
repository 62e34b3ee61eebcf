"""Wrong command-line input: exit code 2 and one line naming the option, never a traceback or a
silent accept (the tools' commands). Run through ``tools.cli.main``."""

from __future__ import annotations

import argparse
import math

import pytest

from tools import cli
from tools.cli import options

LINK = "udpout:127.0.0.1:9"  # never opened: every case is refused before any I/O

# (argv, the option, the offending value as typed, the allowed range as the message states it)
REFUSED = [
    (["simulate", "--bias", "nan"], "--bias", "nan", "a number in [-20, 20]"),
    (["simulate", "--bias", "inf"], "--bias", "inf", "a number in [-20, 20]"),
    (["simulate", "--bias=-inf"], "--bias", "-inf", "a number in [-20, 20]"),  # "--bias -inf" reads as an option
    (["simulate", "--bias", "abc"], "--bias", "abc", "a number in [-20, 20]"),
    (["demo", "--bias", "nan"], "--bias", "nan", "a number in [-20, 20]"),
    (["demo", "--bias", "inf"], "--bias", "inf", "a number in [-20, 20]"),
    # 1e300 overflowed the simulator's float32 SIM_STATE and crashed the bridge mid-flight
    (["demo", "--bias", "1e300"], "--bias", "1e300", "a number in [-20, 20]"),
    (["simulate", "--bias", "-20.5"], "--bias", "-20.5", "a number in [-20, 20]"),
    (["simulate", "--runs", "0"], "--runs", "0", "a whole number >= 1"),
    (["simulate", "--runs", "-2"], "--runs", "-2", "a whole number >= 1"),
    (["envelope", "--runs", "0"], "--runs", "0", "a whole number >= 1"),
    (["simulate", "--runs", "1.5"], "--runs", "1.5", "a whole number >= 1"),
    (["simulate", "--seed", "-1"], "--seed", "-1", "a whole number >= 0"),
    (["demo", "--seed", "-1"], "--seed", "-1", "a whole number >= 0"),
    (["demo", "--gcs-sysid", "0"], "--gcs-sysid", "0", "a whole number in 1..255"),
    (["autopilot", "--gcs-sysid", "256"], "--gcs-sysid", "256", "a whole number in 1..255"),
    # the run must reach the metric window's start (5 s); Scenario's upper bound is a day
    (["simulate", "--duration", "3"], "--duration", "3", "a number in [5, 86400]"),
    (["simulate", "--duration", "nan"], "--duration", "nan", "a number in [5, 86400]"),
    (["envelope", "--duration", "-1"], "--duration", "-1", "a number in [5, 86400]"),
    (["simulate", "--duration", "1e9"], "--duration", "1e9", "a number in [5, 86400]"),
    (["demo", "--speed", "0"], "--speed", "0", "a finite number > 0"),
    (["demo", "--speed", "-4"], "--speed", "-4", "a finite number > 0"),
    (["demo", "--speed", "nan"], "--speed", "nan", "a finite number > 0"),
    (["demo", "--realtime", "--drop", "1"], "--drop", "1", "a number in [0, 1)"),
    (["demo", "--realtime", "--drop", "-0.1"], "--drop", "-0.1", "a number in [0, 1)"),
    (["demo", "--realtime", "--drop", "nan"], "--drop", "nan", "a number in [0, 1)"),
    (["monitor", "--speed", "0"], "--speed", "0", "a finite number > 0"),
    (["monitor", "--speed", "inf"], "--speed", "inf", "a finite number > 0"),
    (["monitor", "--refresh", "0"], "--refresh", "0", "a finite number > 0"),
    (["monitor", "--duration", "nan"], "--duration", "nan", "a finite number > 0"),
    (["monitor", "--sysid", "0"], "--sysid", "0", "a whole number in 1..255"),
    (["monitor", "--sysid", "256"], "--sysid", "256", "a whole number in 1..255"),
    (["report", "x.tlog", "--window", "nan", "10"], "--window", "nan", "a finite number >= 0"),
    (["report", "x.tlog", "--pwm-min", "inf"], "--pwm-min", "inf", "a finite number"),
    (["report", "x.tlog", "--channel", "17"], "--channel", "17", "a whole number in 1..16"),
    (["report", "x.tlog", "--engage-at", "-1"], "--engage-at", "-1", "a finite number >= 0"),
    (["replay", "refly", "x.tlog", "--start", "nan"], "--start", "nan", "a finite number >= 0"),
    (["replay", "refly", "x.tlog", "--sim-sysid", "300"], "--sim-sysid", "300", "a whole number in 1..255"),
    (["replay", "refly", "x.tlog", "--pwm-trim", "nan"], "--pwm-trim", "nan", "a finite number"),
    (["replay", "play", "x.tlog", "--out", LINK, "--speed", "0"], "--speed", "0", "a finite number > 0"),
    (["replay", "play", "x.tlog", "--out", LINK, "--speed", "nan"], "--speed", "nan", "a finite number > 0"),
    (["replay", "play", "x.tlog", "--out", LINK, "--seek", "-1"], "--seek", "-1", "a finite number >= 0"),
    (["replay", "play", "x.tlog", "--out", LINK, "--pause-for", "inf"], "--pause-for", "inf",
     "a finite number >= 0"),
]


def _one_line(err: str) -> str:
    assert "Traceback" not in err
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(("argv", "option", "value", "allowed"), REFUSED, ids=lambda v: " ".join(v)
                         if isinstance(v, list) else None)
def test_a_value_out_of_range_is_refused_with_one_line_naming_it(argv, option, value, allowed, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    line = _one_line(capsys.readouterr().err)
    prog = "pitchloop " + " ".join(argv[:2] if argv[0] == "replay" else argv[:1])
    assert line.startswith(f"{prog}: error: argument {option}")
    assert f"must be {allowed}, got {value!r}" in line


def test_other_argparse_errors_are_one_line_too(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", "--noise", "loud"])
    assert exc.value.code == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("pitchloop simulate: error: argument --noise: invalid choice: 'loud'")
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", "play", "x.tlog"])
    assert exc.value.code == 2
    assert "the following arguments are required: --out" in _one_line(capsys.readouterr().err)


@pytest.mark.system
def test_drop_without_realtime_is_refused_not_ignored(tmp_path, capsys):
    out = tmp_path / "d"
    assert cli.main(["demo", "--drop", "0.2", "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line == "pitchloop demo: error: --drop 0.2 needs --realtime: the lockstep loses no frames"
    assert not out.exists()  # refused before anything was started


@pytest.mark.system
def test_speed_with_realtime_is_refused_not_ignored(tmp_path, capsys):
    out = tmp_path / "d"
    assert cli.main(["demo", "--realtime", "--speed", "4", "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("pitchloop demo: error: --speed 4 ") and "--realtime" in line
    assert not out.exists()


@pytest.mark.parametrize("window", [("5", "1"), ("5", "5")])
def test_report_window_that_does_not_start_before_it_ends_is_refused(demo_recording, window, capsys):
    argv = ["report", str(demo_recording / "autopilot-sim.tlog"), "--window", *window]
    assert cli.main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    want = f"--window T0 T1 must satisfy 0 <= T0 < T1 (finite, s), got {' '.join(window)}"
    assert line == f"pitchloop report: error: {want}"


def test_report_pwm_range_is_checked_as_replay_checks_it(capsys):
    assert cli.main(["report", "x.tlog", "--pwm-min", "1500", "--pwm-max", "1500"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("pitchloop report: error: PWM range must satisfy min < trim < max")
    # a range given high to low is a reversed channel, not an error: the file is what is missing
    assert cli.main(["report", "x.tlog", "--pwm-min", "2000", "--pwm-max", "1000"]) == 2
    assert _one_line(capsys.readouterr().err) == "pitchloop report: error: x.tlog: no such file"


@pytest.mark.parametrize(("extra", "message"), [
    (["--seek", "2", "--until", "1"], "--until (1 s) must be after --seek (2 s)"),
    (["--pause-for", "1"], "--pause-for 1 needs --pause-at: there is no pause to hold"),
])
def test_replay_play_window_and_pause_that_cannot_act_are_refused(demo_recording, extra, message, capsys):
    argv = ["replay", "play", str(demo_recording / "autopilot-sim.tlog"), "--out", LINK, *extra]
    assert cli.main(argv) == 2
    assert _one_line(capsys.readouterr().err) == f"pitchloop replay play: error: {message}"


# --------------------------------------------------------------------------- the helpers


def test_helpers_accept_their_boundaries_and_refuse_just_beyond():
    tiny = 5e-324  # the smallest positive float: > 0, so a positive value
    assert options.positive_float(str(tiny)) == tiny
    assert options.fraction("0") == 0.0 and options.fraction(repr(math.nextafter(1.0, 0.0))) < 1.0
    assert options.non_negative_float("0") == 0.0
    assert options.finite_float("-1e308") == -1e308
    assert options.sysid("1") == 1 and options.sysid("255") == 255
    assert options.port("1") == 1 and options.port("65535") == 65535
    assert options.float_in(0.0, 1.0, lo_open=True)("1") == 1.0
    for parse, text in [(options.positive_float, "0"), (options.positive_float, "-0.0"),
                        (options.fraction, "1"), (options.non_negative_float, "-1e-300"),
                        (options.finite_float, "1e309"),  # overflows to inf when parsed
                        (options.sysid, "0"), (options.sysid, "256"), (options.port, "0"),
                        (options.port, "65536"), (options.port, "80.0"), (options.positive_int, "0"),
                        (options.float_in(0.0, 1.0, lo_open=True), "0")]:
        with pytest.raises(argparse.ArgumentTypeError, match=f"got {text!r}"):
            parse(text)


@pytest.mark.parametrize("argv", [
    ["monitor", "udpin:0.0.0.0:99999", "--duration", "1"],
    ["replay", "play", "x.tlog", "--out", "udpout:127.0.0.1:99999"],
])
def test_a_port_out_of_range_is_refused_as_an_argument_not_a_traceback(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "must be a whole number in 1..65535, got '99999'" in _one_line(capsys.readouterr().err)


def test_a_file_to_write_in_a_missing_directory_is_refused_before_any_work(tmp_path, capsys):
    """It was found after the flight (or the whole tune), and what came after it was not written either."""
    for argv in (["simulate", "--json", str(tmp_path / "no" / "s.json")],
                 ["tune", "--law", "pid", "--write", str(tmp_path / "no" / "x.parm")],
                 ["report", "x.tlog", "--plot", str(tmp_path)]):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2
        assert "no directory" in (line := _one_line(capsys.readouterr().err)) or "is a directory" in line


def test_an_output_that_is_the_input_is_refused_and_the_input_kept(tmp_path, capsys):
    """`report X.tlog --json X.tlog` replaced the flight log with 3 kB of JSON."""
    log = tmp_path / "flight.tlog"
    log.write_bytes(b"\x00" * 64)
    params = tmp_path / "p.parm"
    params.write_text("PTCH_LAMBDA 6\n")
    for argv, what in ((["report", str(log), "--json", str(log)], "the tlog"),
                       (["replay", "refly", str(log), "--plot", str(log)], "the tlog"),
                       (["simulate", "--params", str(params), "--json", str(params)], "--params")):
        assert cli.main(argv) == 2
        assert f"is the file of {what}: it would be overwritten" in _one_line(capsys.readouterr().err)
    assert log.read_bytes() == b"\x00" * 64 and params.read_text() == "PTCH_LAMBDA 6\n"
