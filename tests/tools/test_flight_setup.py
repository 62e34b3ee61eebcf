"""One ``FlightSetup`` from the command line to the flight: the demo's two processes fly exactly the
in-process flight of the same setup, disturbances, faults and parameter overrides included."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.wire.frames import command_to_control, control_to_command
from sim_bridge.bridge import read_true_log
from sim_bridge.disturbances import OneMinusCosineGust
from sim_bridge.faults import WorldFaults
from tools.cli import build_parser
from tools.cli.options import fault_item, setup_from_args
from tools.demo import run_demo
from tools.flight_setup import FlightSetup

# In-process against over-the-wire, bit for bit, through the plant's expm-derived matrices.
pytestmark = pytest.mark.float_sensitive

DEMO = ["demo", "--point", "b", "--duration", "8", "--seed", "4", "--param", "PTCH_K1_SCALE=1.5",
        "--gust", "30", "--gust-start", "6", "--gust-length", "0.5", "--fault", "servo_stop_scale=2",
        "--fault", "pitot_bias_pa=500"]


def test_the_command_line_becomes_one_setup():
    setup = setup_from_args(build_parser().parse_args(DEMO))
    assert setup.point.id == "b" and setup.seed == 4 and setup.scenario.duration_s == 8.0
    assert setup.params["PTCH_K1_SCALE"] == 1.5
    assert setup.gust == OneMinusCosineGust(30.0, 6.0, 0.5)
    assert setup.faults == WorldFaults(servo_stop_scale=2.0, pitot_bias_pa=500.0)
    assert setup.schedule_name == "levant2000" and setup.schedule is not None
    sim = build_parser().parse_args(["sim", *setup.sim_argv()])
    assert (sim.point, sim.seed, sim.duration) == ("b", 4, 8.0)
    assert (sim.gust, sim.gust_start, sim.gust_length) == (30.0, 6.0, 0.5)
    assert dict(sim.fault) == {"servo_stop_scale": 2.0, "pitot_bias_pa": 500.0}


def test_a_fault_option_names_a_field_and_a_finite_number():
    assert fault_item("h_scale=0.5") == ("h_scale", 0.5)
    for bad in ("h_scale", "wind=3", "h_scale=nan", "h_scale=lots"):
        with pytest.raises(Exception, match="NAME=VALUE"):
            fault_item(bad)


@pytest.mark.system
def test_the_demo_flies_the_in_process_flight_of_its_setup_bit_for_bit(tmp_path):
    setup = setup_from_args(build_parser().parse_args(DEMO))
    run_demo(tmp_path, setup)
    log = read_true_log(tmp_path / "true_state.csv")
    result = setup.fly()
    for column, ours in (("theta_rad", result.theta_rad), ("q_rad_s", result.q_rad_s), ("v_rad", result.v_rad)):
        assert np.array_equal(log[column], ours[0]), column
    x = np.stack([log[c] for c in ("x1_ft_s", "x2_ft_s", "x3_ft", "x4_rad", "x5_rad_s")], axis=1)
    assert np.array_equal(x, result.x[0])
    wire_u = control_to_command(command_to_control(result.u_rad[0]))
    assert np.array_equal(log["u_rad"][:-1], wire_u[:-1])
    # the overrides reached the flight: the gust moved the aircraft, the faster law reverses more
    plain = FlightSetup(setup.point, seed=4, scenario=setup.scenario).fly()
    assert not np.array_equal(plain.theta_rad, result.theta_rad)
