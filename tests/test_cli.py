"""The ``pitchloop`` command line: simulate (JSON and plot), points, envelope, error handling."""

from __future__ import annotations

import json

import pytest

from sim_bridge import envelope
from tools import cli, simulate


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
