"""The robustness campaign: its quick grid on a real Dask LocalCluster, its cache, its batches."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from tools.campaign import BATCH_CELLS, batched, cell_key, code_fingerprint
from tools.campaign_grid import FAMILIES, QUICK, Cell, Level, cells, run_batch, run_cell
from tools.cli import main


@pytest.mark.system
def test_quick_campaign_runs_on_a_local_cluster_streams_its_table_and_resumes_from_the_cache(tmp_path, capsys):
    out = tmp_path / "campaign"
    assert main(["campaign", "--quick", "--out", str(out), "--workers", "2"]) == 0
    first = capsys.readouterr().out
    rows = list(csv.DictReader((out / "results.csv").open()))
    # 2 points x 2 controllers x (bias: nominal and +2; turbulence moderate; servo step x2)
    assert len(rows) == 2 * 2 * 4
    assert {r["family"] for r in rows} == set(QUICK["families"])
    assert {r["controller"] for r in rows} == {"hybrid", "pid"} and {r["point"] for r in rows} == {"a", "b"}
    assert all(r["error"] == "" and int(r["runs"]) == 5 for r in rows)
    for r in rows:  # every cell flew the paper's scenario well inside the loss-of-control bound
        assert 0.0 < float(r["rms_mean"]) < 1.0 and int(r["diverged"]) == 0
    bias2 = [r for r in rows if r["level"] == "bias +2 rad/s^2" and r["controller"] == "hybrid"]
    assert len(bias2) == 2 and all(int(r["diverged"]) == 0 for r in bias2)
    doc = json.loads((out / "results.json").read_text())
    assert doc["format"] == "pitchloop-campaign-1" and doc["cells"] == 16 and doc["flown"] == 16
    assert "16 cells (16 flown" in first

    assert main(["campaign", "--quick", "--out", str(out)]) == 0
    assert "16 cells (0 flown" in capsys.readouterr().out
    again = list(csv.DictReader((out / "results.csv").open()))
    key = lambda r: (r["family"], r["level"], r["controller"], r["point"])  # noqa: E731
    assert {key(r): r["rms_mean"] for r in again} == {key(r): r["rms_mean"] for r in rows}


def _spec(setup: dict, runs: int = 4, point: str = "b", controller: str = "hybrid") -> dict:
    return {"point": {"plant": "delilah", "id": point}, "controller": controller, "runs": runs, "seed": 3,
            "setup": setup}


def test_a_batch_flies_each_cell_exactly_as_it_flies_alone():
    """Same machine, same code: the blocks of one world give each cell's numbers to the bit."""
    setups = [{}, {"bias_rad_s2": -1.0}, {"turbulence": "severe"}, {"faults": {"g_spread": 0.3, "h_scale": 0.7}},
              {"faults": {"static_bias_pa": 4000.0, "noise_scale": 3.0}}]
    specs = [_spec(s) for s in setups]
    together = run_batch(specs)
    for spec, rec in zip(specs, together, strict=True):
        alone = run_cell(spec)
        assert {k: v for k, v in alone.items() if k != "wall_s"} == {k: v for k, v in rec.items() if k != "wall_s"}


def test_a_bad_cell_is_an_error_record_and_does_not_spoil_its_batch():
    good, bad = _spec({"bias_rad_s2": 0.5}), _spec({"bias_rad_s2": 0.5, "wind": 3})
    recs = run_batch([good, bad])
    assert recs[0]["error"] == "" and recs[0]["rms_mean"] > 0
    assert "unknown setup ['wind']" in recs[1]["error"] and recs[1]["rms_mean"] is None


def test_cells_are_keyed_by_what_they_fly_not_by_their_family():
    fam = {f.name: f for f in FAMILIES}
    nominal_in_bias = [c for c in cells((fam["bias"],), ("hybrid",), 20, 0, ("a",)) if c.level.label == "nominal"]
    nominal_in_noise = [c for c in cells((fam["noise"],), ("hybrid",), 20, 0, ("a",)) if c.level.label == "nominal"]
    fp = code_fingerprint()
    assert cell_key(nominal_in_bias[0], fp) == cell_key(nominal_in_noise[0], fp)
    other_seed = Cell("bias", Level("nominal", 0.0), "hybrid", {"plant": "delilah", "id": "a"}, 20, 1)
    assert cell_key(other_seed, fp) != cell_key(nominal_in_bias[0], fp)
    assert cell_key(nominal_in_bias[0], fp) != cell_key(nominal_in_bias[0], fp + "changed code")


def test_batches_group_cells_that_can_share_a_world():
    todo = [(f"k{i}", _spec(s)) for i, s in enumerate(
        [{}, {"bias_rad_s2": 1.0}, {"faults": {"extra_delay_s": 0.025}}, {"profile": "step"}, {"turbulence": "light"}])]
    todo += [(f"p{i}", _spec({"bias_rad_s2": float(i)}, controller="pid")) for i in range(BATCH_CELLS + 1)]
    sizes = sorted(len(b) for b in batched(todo))
    # hybrid: {nominal, bias, light} share one world; the delay and the step profile fly alone;
    # pid: 13 cells in batches of at most 12
    assert sizes == [1, 1, 1, 3, BATCH_CELLS]


def test_the_default_grid_has_eight_families_of_forty_two_points_for_two_controllers():
    from tools.campaign import campaign_grid

    grid = campaign_grid()
    delilah = {c.family for c in grid if c.point["plant"] == "delilah"}
    assert len(delilah) >= 8
    for family in delilah:
        fam_cells = [c for c in grid if c.family == family]
        assert {c.controller for c in fam_cells} == {"hybrid", "pid"}
        assert len({c.point["id"] for c in fam_cells}) == 42 and {c.runs for c in fam_cells} == {20}


@pytest.mark.system
@pytest.mark.parametrize("text", ["--families wind", "--controllers lqr", "--points zz9"])
def test_unknown_names_are_refused_by_the_parser(text, capsys):
    with pytest.raises(SystemExit):
        main(["campaign", *text.split()])
    assert "unknown" in capsys.readouterr().err


def test_bias_two_at_point_a_loses_no_hybrid_run():
    """The campaign's hard case: 2 rad/s^2 at point a, 20 runs (23 deg of pitch at engagement)."""
    rec = run_cell({"point": {"plant": "delilah", "id": "a"}, "controller": "hybrid", "runs": 20, "seed": 0,
                    "setup": {"bias_rad_s2": 2.0}})
    assert rec["error"] == "" and rec["diverged"] == 0
    assert np.isfinite(rec["rms_mean"]) and rec["max_e_worst"] < 10.0


@pytest.mark.system
def test_an_existing_cluster_is_used_through_its_scheduler_address(tmp_path, capsys):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        rc = main(["campaign", "--families", "bias", "--levels", "nominal,bias +1 rad/s^2", "--points", "a",
                   "--runs", "2", "--out", str(tmp_path), "--scheduler", cluster.scheduler_address])
        assert rc == 0
        assert "pitchloop-cells" in cluster.scheduler.task_prefixes  # the cells ran on this cluster
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert len(rows) == 4 and all(r["error"] == "" for r in rows)
    assert "4 cells (4 flown" in capsys.readouterr().out
