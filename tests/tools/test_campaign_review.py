"""Review of the robustness campaign: defects found, each pinned by a test."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_bridge.envelope import get_point
from sim_bridge.faults import NOMINAL, WorldFaults
from sim_bridge.world import SimWorld
from tools.campaign_grid import run_batch, run_cell
from tools.cli import main


def _spec(setup: dict, runs: int, point: str = "b") -> dict:
    return {"point": {"plant": "delilah", "id": point}, "controller": "hybrid", "runs": runs, "seed": 3,
            "setup": setup}


def test_a_batch_of_one_run_cells_flies_each_cell_exactly_as_it_flies_alone():
    """--runs 1 is allowed: a cell's numbers must not depend on what it was batched with."""
    specs = [_spec({}, 1), _spec({"bias_rad_s2": -1.0}, 1)]
    together = run_batch(specs)
    for spec, rec in zip(specs, together, strict=True):
        alone = run_cell(spec)
        assert {k: v for k, v in alone.items() if k != "wall_s"} == {k: v for k, v in rec.items() if k != "wall_s"}


def test_fault_blocks_of_a_noiseless_world_measure_every_run():
    world = SimWorld(get_point("a"), 4, noise="none", seed=0, faults=(NOMINAL, WorldFaults(noise_scale=2.0)))
    frame, plain = world.sensor_frame(), SimWorld(get_point("a"), 4, noise="none", seed=0).sensor_frame()
    assert np.shape(frame.pitch_rad) == (4,) and np.array_equal(frame.pitch_rad, plain.pitch_rad)


@pytest.mark.system
def test_a_level_label_that_matches_no_chosen_family_is_refused(capsys):
    rc = main(["campaign", "--families", "bias,gust", "--levels", "nominal,bias +2", "--points", "a", "--list"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "bias +2" in err and "bias +2 rad/s^2" in err  # the bad label, and the valid ones


def test_the_report_links_no_heat_map_it_did_not_draw(tmp_path):
    """A partial campaign (no row at a family's harsh level) must not link a missing or stale figure."""
    from tools.campaign_report import write_report

    fam = {"name": "bias", "title": "Pitching-moment bias", "x_label": "bias", "why": "why", "plant": "delilah",
           "x_ticks": [], "harsh": "bias +2 rad/s^2",
           "levels": [{"label": "nominal", "x": 0.0, "series": "", "setup": {}},
                      {"label": "bias +2 rad/s^2", "x": 2.0, "series": "", "setup": {"bias_rad_s2": 2.0}}]}
    rows = [{"family": "bias", "level": "nominal", "series": "", "controller": c, "point": "a", "runs": 2,
             "seed": 0, "rms_mean": 0.05, "rms_worst": 0.06, "max_e_worst": 0.1, "rev_per_s": 8.0, "diverged": 0,
             "mach": 0.3, "altitude_ft": 0.0, "error": ""} for c in ("hybrid", "pid")]
    docs = tmp_path / "docs"
    (docs / "figures").mkdir(parents=True)
    stale = docs / "figures" / "robustness_map_bias.png"
    stale.write_bytes(b"an old campaign's figure")
    page = write_report({"cells": 2, "rows": rows, "families": [fam]}, docs)
    text = page.read_text()
    assert "robustness_map_bias.png" not in text
    assert not stale.exists()


def _one_cell_campaign(out) -> int:
    return main(["campaign", "--families", "bias", "--levels", "nominal", "--points", "a", "--controllers", "pid",
                 "--runs", "1", "--in-process", "--out", str(out)])


@pytest.mark.system
def test_a_cache_record_that_parses_but_lacks_the_metrics_or_is_of_another_cell_is_flown_again(tmp_path, capsys):
    import json

    assert _one_cell_campaign(tmp_path) == 0
    (path,) = (tmp_path / "cache").glob("*.json")
    good = json.loads(path.read_text())
    capsys.readouterr()
    for bad in ({"key": good["key"]},  # a record cut down to its key
                {**good, "spec": {**good["spec"], "runs": 7}}):  # a file of another cell under this name
        path.write_text(json.dumps(bad))
        assert _one_cell_campaign(tmp_path) == 0
        assert "1 cells (1 flown" in capsys.readouterr().out
        assert json.loads(path.read_text()) == {**good, "wall_s": json.loads(path.read_text())["wall_s"]}


@pytest.mark.system
@pytest.mark.parametrize("edit, why", [
    ({"rms_mean": 999.0}, "rms_mean 999.0"),
    ({"rms_worst": "abc"}, "rms_worst 'abc'"),
    ({"max_e_worst": float("nan")}, "max_e_worst nan"),
    ({"diverged": 20}, "runs lost 20 of 1 runs"),
    ({"rev_per_s": -1.0}, "rev_per_s -1.0"),
    ({"point_id": "b"}, "point 'b', not the cell's 'a'"),
])
def test_a_cache_record_with_values_no_cell_can_have_is_flown_again_with_a_warning(tmp_path, capsys, edit, why):
    assert _one_cell_campaign(tmp_path) == 0
    (path,) = (tmp_path / "cache").glob("*.json")
    good = json.loads(path.read_text())
    path.write_text(json.dumps({**good, **edit}))  # valid JSON (NaN too, as Python writes it), wrong contents
    capsys.readouterr()
    assert _one_cell_campaign(tmp_path) == 0
    out, err = capsys.readouterr()
    assert "1 cells (1 flown" in out and f"{path.name}: {why}: flown again" in err
    again = json.loads(path.read_text())
    assert again == {**good, "wall_s": again["wall_s"]}


@pytest.mark.system
def test_cells_flown_by_workers_running_other_code_are_errors_and_not_cached(tmp_path, monkeypatch, capsys):
    """--scheduler: a worker of another pitchloop version would be cached under this client's code."""
    import threading

    from distributed import Client, LocalCluster

    import tools.campaign as campaign

    real = campaign.code_fingerprint
    main_thread = threading.main_thread()
    monkeypatch.setattr(campaign, "code_fingerprint",
                        lambda *a: real(*a) if threading.current_thread() is main_thread else "other code")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster):
        rc = main(["campaign", "--families", "bias", "--levels", "nominal", "--points", "a", "--controllers", "pid",
                   "--runs", "1", "--out", str(tmp_path), "--scheduler", cluster.scheduler_address])
    assert rc == 1
    assert "FAILED bias / nominal / pid / a: worker: RuntimeError" in capsys.readouterr().out
    assert not list((tmp_path / "cache").glob("*.json"))


@pytest.mark.system
@pytest.mark.parametrize("extra", [["--families", "gust"], ["--levels", "nominal"], ["--points", "h00-m40"]])
def test_quick_refuses_selectors_it_would_ignore(extra, capsys):
    assert main(["campaign", "--quick", *extra, "--list"]) == 2
    assert "--quick" in capsys.readouterr().err


def test_the_cache_key_changes_with_the_jsbsim_the_numbers_came_from(monkeypatch):
    """The T-38's aerodynamics ship with the jsbsim package: an upgrade must not be served stale cells."""
    import importlib.metadata

    from tools.campaign import code_fingerprint

    before = code_fingerprint()
    real = importlib.metadata.version
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.0-other" if name == "jsbsim" else real(name))
    assert code_fingerprint() != before


def test_a_fractional_servo_move_interval_is_refused_not_truncated():
    with pytest.raises(ValueError, match="servo_move_interval"):
        WorldFaults(servo_move_interval=2.5)


def test_the_air_data_family_says_the_altitude_error_its_static_bias_makes():
    import re

    from scipy.optimize import brentq

    from autopilot.core import units
    from autopilot.core.atmosphere import static_pressure_pa
    from tools.campaign_grid import FAMILY_BY_NAME

    why = FAMILY_BY_NAME["air_data"].why.replace(",", "")
    said = re.search(r"reads as (\d+) ft lower at sea level and (\d+) ft lower at 30000 ft", why)
    assert said, why
    for h_ft, text in zip((0.0, 30000.0), said.groups(), strict=True):
        p_pa = static_pressure_pa(units.ft_to_m(h_ft)) + 4000.0
        reads_ft = units.m_to_ft(brentq(lambda h_m, p_pa=p_pa: static_pressure_pa(h_m) - p_pa, -3000.0, 12000.0))
        assert abs(float(text) - (h_ft - reads_ft)) < 0.05 * (h_ft - reads_ft), (text, h_ft - reads_ft)


def test_the_bias_family_says_what_share_of_the_law_authority_two_rad_s2_is():
    import re

    from tools.campaign_grid import FAMILY_BY_NAME

    said = re.search(r"2 rad/s\^2 is (\d+) % of the law's authority at point a .*?, (\d+) % at b",
                     FAMILY_BY_NAME["bias"].why)
    assert said, FAMILY_BY_NAME["bias"].why
    for point, text in zip("ab", said.groups(), strict=True):
        share = 100.0 * 2.0 / (get_point(point).H[4] * 0.209)
        assert abs(float(text) - share) < 0.05 * share, (point, text, share)


@pytest.mark.system
def test_a_law_with_a_parameter_file_is_its_own_controller_keyed_by_the_values(tmp_path, capsys):
    """`--controllers hybrid,hybrid@FILE`: the file's values fly as a controller of their own, named
    hybrid@STEM; its cells are keyed by the values (a rerun comes from the cache, an edited file
    does not); a set outside the validated region is refused before anything flies."""
    k1 = tmp_path / "k1.parm"
    k1.write_text("PTCH_K1_SCALE 2.4\n")
    out = tmp_path / "out"
    argv = ["campaign", "--families", "gust", "--levels", "30 ft/s over 0.5 s", "--points", "a", "--runs", "2",
            "--in-process", "--out", str(out), "--controllers", f"hybrid,hybrid@{k1}"]
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    rows = {r["controller"]: r for r in doc["rows"]}
    assert set(rows) == {"hybrid", "hybrid@k1"} and rows["hybrid"]["key"] != rows["hybrid@k1"]["key"]
    # The paper's gains against K1 x 2.4 in this gust (measured: 0.077 deg at a over 20 runs).
    assert rows["hybrid@k1"]["rms_mean"] < 0.5 * rows["hybrid"]["rms_mean"]
    assert main(argv) == 0 and json.loads((out / "results.json").read_text())["flown"] == 0
    k1.write_text("PTCH_K1_SCALE 2.0\n")
    assert main(argv) == 0 and json.loads((out / "results.json").read_text())["flown"] == 1
    bad = tmp_path / "bad.parm"
    bad.write_text("PTCH_K1_SCALE 2.4\nPTCH_ST_LAMBDA 0.069\nPTCH_U_MAX 0.446\nPTCH_MU 0.23\n")
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main([*argv[:-1], f"hybrid@{bad}"])
    assert "outside the validated region" in capsys.readouterr().err
