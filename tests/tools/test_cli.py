"""The ``pitchloop`` command line: simulate (JSON and plot), points, envelope, error handling, --version,
a closed pipe, every option's help, and what demo and campaign print."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge import envelope
from tools import cli, demo, simulate
from tools.cli.options import setup_from_args


def test_simulate_writes_json_and_png(tmp_path, capsys):
    out_json, out_png = tmp_path / "a.json", tmp_path / "a.png"
    rc = cli.main(["simulate", "--point", "a", "--runs", "2", "--json", str(out_json), "--plot", str(out_png)])
    assert rc == 0  # no run diverged
    rec = json.loads(out_json.read_text())
    assert {"id", "p_psf", "mach", "altitude_ft", "runs", "metrics", "diverged_runs"} <= set(rec)
    assert (rec["id"], rec["p_psf"], rec["mach"], rec["altitude_ft"]) == ("a", 200.0, 0.4, 4376.0)
    assert rec["runs"] == 2 and rec["diverged_runs"] == 0
    rms = rec["metrics"]["rms_error_deg"]
    assert set(rms) == {"mean", "worst"}
    assert 0.0 < rms["mean"] <= rms["worst"] < 0.05
    for name in ("max_error_deg", "q_rms_error_deg_s", "servo_reversals_per_s", "convergence_time_s"):
        assert set(rec["metrics"][name]) == {"mean", "worst"}
    assert "diverged_runs" not in rec["metrics"]
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "point a: p = 200 psf, M = 0.40" in out and "plot written to" in out


def test_points_lists_a_b_and_the_42_grid_points(capsys):
    assert cli.main(["points"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    header, rows = lines[0], lines[1:]
    assert header.split()[:4] == ["id", "altitude_ft", "mach", "p_psf"]
    assert len(rows) == 44
    ids = [r.split()[0] for r in rows]
    assert ids[:2] == ["a", "b"]
    assert len(set(ids)) == 44
    assert all(i.startswith("h") and "-m" in i for i in ids[2:])
    assert rows[0].split()[-1] == "paper" and rows[2].split()[-1] == "reconstructed"


def test_bad_point_id_exits_2_and_lists_the_valid_ids(capsys):
    rc = cli.main(["simulate", "--point", "zz", "--runs", "1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "pitchloop simulate: error: unknown flight point 'zz'" in err
    assert "valid ids: a, b, " in err
    for pid in envelope.point_ids():
        assert pid in err


def test_bad_parameter_override_exits_2_naming_it(capsys):
    rc = cli.main(["simulate", "--runs", "1", "--param", "PTCH_LAMBDA=500"])
    assert rc == 2
    assert "PTCH_LAMBDA must be in [4.1, 10] 1/s, got '500'" in capsys.readouterr().err


def test_zero_runs_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", "--runs", "0"])
    assert exc.value.code == 2
    assert "argument --runs: must be a whole number >= 1, got '0'" in capsys.readouterr().err


def test_unknown_subcommand_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["fly"])
    assert exc.value.code == 2


def test_envelope_command_on_a_reduced_grid(tmp_path, monkeypatch, capsys):
    # The full 42-point `envelope --runs 1 --duration 6` takes ~40 s, too slow here; the command's
    # logic is the same on two grid points (patched in), so fly those.
    two = envelope.grid_points()[:2]
    monkeypatch.setattr(simulate, "grid_points", lambda: two)
    out_json = tmp_path / "env.json"
    rc = cli.main(["envelope", "--runs", "1", "--duration", "6", "--json", str(out_json)])
    assert rc == 0
    records = json.loads(out_json.read_text())["points"]
    assert [r["id"] for r in records] == [p.id for p in two]
    assert all(r["diverged_runs"] == 0 and r["runs"] == 1 for r in records)
    out = capsys.readouterr().out
    assert "2 points: worst mean RMS e" in out


@pytest.mark.skip(reason="the full 42-point envelope takes ~40 s (over the ~15 s budget); "
                  "see test_envelope_command_on_a_reduced_grid")
def test_envelope_command_full_grid(tmp_path):
    assert cli.main(["envelope", "--runs", "1", "--duration", "6"]) == 0


# --------------------------------------------------------------------------- the command line itself


def test_version_is_the_installed_distributions(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"pitchloop {importlib.metadata.version('pitchloop')}\n"


def test_version_says_plainly_when_pitchloop_is_not_installed(monkeypatch):
    def absent(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", absent)
    assert cli.version_text().startswith("pitchloop: version unknown (not installed")


@pytest.mark.system
def test_a_closed_stdout_pipe_ends_the_command_quietly():
    """`pitchloop points | head -1`: the reader is gone before the first write (its end of the pipe is
    closed), so every write fails; the command stops with no message and no traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "points"], stdout=write_end,
                              stderr=subprocess.PIPE, timeout=60)
    finally:
        os.close(write_end)
    assert proc.stderr == b""
    assert proc.returncode == 0


@pytest.mark.system
def test_a_closed_stdout_pipe_ends_a_command_printing_through_rich_quietly_too():
    """rich's console ends the process with 1 on a broken pipe; `report --check | head -1` would read as a failed
    check: the command line ends it as any closed pipe, 0 and no message."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "simulate", "--runs", "1"], stdout=write_end,
                              stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write_end)
    assert proc.returncode == 0, proc.stderr
    assert b"Traceback" not in proc.stderr


def _actions(parser: argparse.ArgumentParser, command: str = "pitchloop"):
    """(command, action) for every option and positional of the parser and of its sub-commands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, f"{command} {name}")
        elif not isinstance(action, argparse._HelpAction):
            yield command, action


def test_every_option_of_every_command_has_help():
    actions = list(_actions(cli.build_parser()))
    assert len({command for command, _ in actions}) >= 14  # every sub-command was walked
    missing = [(command, "/".join(a.option_strings) or a.dest) for command, a in actions
               if not (a.help and a.help.strip() and a.help != argparse.SUPPRESS)]
    assert missing == []


@pytest.mark.system
def test_demo_passes_each_gcs_sysid_to_the_autopilot_as_its_own_option_takes_it(tmp_path, monkeypatch):
    started = {}

    def fly(out, sim_cmd, ap_cmd, timeout_s):
        started["autopilot"] = ap_cmd
        raise demo.DemoError("stopped before any child starts")

    monkeypatch.setattr(demo, "_fly_children", fly)
    assert cli.main(["demo", "--gcs-sysid", "245", "--gcs-sysid", "7", "--out", str(tmp_path)]) == 1
    argv = started["autopilot"]
    child = cli.build_parser().parse_args(argv[argv.index("autopilot"):])
    assert child.command == "autopilot" and child.gcs_sysid == [245, 7]
    assert cli.main(["demo", "--out", str(tmp_path)]) == 1
    assert "--gcs-sysid" not in started["autopilot"]  # none given: the autopilot's default


@pytest.mark.system
def test_demo_lists_exactly_the_files_it_wrote(tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "mav.tlog").write_bytes(b"")  # a ground station's log kept in the same folder
    assert cli.main(["demo", "--duration", "6", "--out", str(out)]) == 0
    wrote = [line for line in capsys.readouterr().out.splitlines() if "wrote in" in line]
    assert len(wrote) == 1
    listed = wrote[0].split(": ", 1)[1].split(", ")
    assert listed == sorted(p.name for p in out.iterdir() if p.name != "mav.tlog")
    assert {"true_state.csv", "autopilot-gcs0.tlog", "autopilot-sim.tlog", "sim.tlog", "demo.png",
            "summary.json"} <= set(listed)


@pytest.mark.system
def test_campaign_prints_its_verdict_per_family(tmp_path, capsys):
    assert cli.main(["campaign", "--quick", "--runs", "1", "--in-process", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    results = json.loads((tmp_path / "results.json").read_text())
    assert out.index("results.json") < out.index("mean RMS e over each family's cells")
    lines = out.splitlines()
    header = next(line for line in lines if line.strip().startswith("family"))
    assert header.split() == ["family", "hybrid", "[deg]", "PID", "[deg]", "lower", "hybrid", "runs", "lost",
                              "PID", "runs", "lost"]
    for fam in results["families"]:
        row = next(line for line in lines if line.strip().startswith(fam["title"]))
        figures = row.strip()[len(fam["title"]):].split()
        mean = {c: np.mean([r["rms_mean"] for r in results["rows"] if r["family"] == fam["name"]
                            and r["controller"] == c]) for c in ("hybrid", "pid")}
        runs = sum(r["runs"] for r in results["rows"] if r["family"] == fam["name"] and r["controller"] == "pid")
        assert [float(x) for x in figures[:2]] == pytest.approx([mean["hybrid"], mean["pid"]], abs=5e-5)
        assert figures[2] == ("hybrid" if mean["hybrid"] < mean["pid"] else "PID")
        assert figures[3:] == [f"0/{runs}", f"0/{runs}"]


def test_simulate_plot_shows_the_whole_tracking_error(monkeypatch, tmp_path):
    from tools import plots

    args = cli.build_parser().parse_args(["simulate", "--runs", "4"])
    result = setup_from_args(args).fly(args.runs)
    figures = []
    monkeypatch.setattr(plots.plt, "close", figures.append)
    plots.plot_run(result, tmp_path / "a.png")
    error_axes = figures[0].axes[5]
    assert error_axes.get_ylabel() == "tracking error [deg]"
    e = np.degrees(result.theta_rad - result.theta_c_rad)
    lo, hi = error_axes.get_ylim()
    assert lo <= (e.mean(0) - 2 * e.std(0)).min() and (e.mean(0) + 2 * e.std(0)).max() <= hi
    assert max(abs(lo), abs(hi)) > 0.3  # point a's transient passes the old fixed +/- 0.3 deg
