"""The faulty world of the robustness campaign: plant model error, sensor and servo faults, turbulence."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.core import units
from sim_bridge.disturbances import DrydenGust, dryden_intensity
from sim_bridge.envelope import FlightPoint, get_point
from sim_bridge.faults import AERODYNAMIC_ENTRIES, FaultBlocks, WorldFaults
from sim_bridge.plant import Plant
from sim_bridge.servo import STEP_RAD, StepperServo
from sim_bridge.world import SimWorld

A = get_point("a")


def test_nominal_faults_are_the_nominal_world_to_the_bit():
    worlds = [SimWorld(A, 3, seed=4), SimWorld(A, 3, seed=4, faults=WorldFaults())]
    for _ in range(20):
        frames = [w.sensor_frame() for w in worlds]
        assert np.array_equal(frames[0].pitch_rad, frames[1].pitch_rad)
        for w in worlds:
            from autopilot.wire.frames import ActuatorCommand

            w.advance(ActuatorCommand(np.full(3, 0.01), np.zeros(3)))
    assert np.array_equal(worlds[0].plant.x, worlds[1].plant.x)


def test_h_scale_is_a_plant_whose_control_column_is_scaled():
    """Same machine, same arithmetic: the per-run model path equals a point built with 2 H."""
    G, H = WorldFaults(h_scale=2.0).plant_model(A, 2, seed=0)
    assert np.array_equal(H, np.stack([A.H * 2.0] * 2)) and np.array_equal(G[0], A.G)
    doubled = FlightPoint("a2", A.altitude_ft, A.mach, A.p_psf, A.G, A.H * 2.0, True)
    ref, per_run = Plant(doubled, 1 / 512, 2), Plant(A, 1 / 512, 2, (G, H))
    for k in range(50):
        ref.step(0.01 * np.sin(k / 7.0), 0.3, 2.0)
        per_run.step(0.01 * np.sin(k / 7.0), 0.3, 2.0)
    np.testing.assert_allclose(per_run.x, ref.x, rtol=1e-12, atol=1e-15)


def test_g_spread_perturbs_only_aerodynamic_entries_within_the_spread_and_per_run():
    G, _ = WorldFaults(g_spread=0.3).plant_model(A, 50, seed=1)
    ratio = np.divide(G, A.G, out=np.ones_like(G), where=A.G != 0)
    mask = np.zeros((5, 5), dtype=bool)
    for i, j in AERODYNAMIC_ENTRIES:
        mask[i, j] = True
    assert np.all(ratio[:, ~mask] == 1.0)  # gravity, kinematics, the h-dot and theta-dot rows
    active = ratio[:, mask & (A.G != 0)]
    assert np.all(np.abs(active - 1.0) <= 0.3) and active.std() > 0.1  # U(-0.3, 0.3): sd 0.17
    assert not np.array_equal(G[0], G[1])
    G2, _ = WorldFaults(g_spread=0.3).plant_model(A, 50, seed=1)
    assert np.array_equal(G, G2)


def test_port_errors_read_in_the_pressures_as_a_pitot_static_system_has_them():
    clean = SimWorld(A, 1, noise="none").sensor_frame()
    static = SimWorld(A, 1, noise="none", faults=WorldFaults(static_bias_pa=400.0)).sensor_frame()
    pitot = SimWorld(A, 1, noise="none", faults=WorldFaults(pitot_bias_pa=-300.0)).sensor_frame()
    hpa = units.pa_to_hpa
    assert static.press_abs_hpa == pytest.approx(clean.press_abs_hpa + hpa(400.0), abs=1e-4)
    assert static.press_diff_hpa == pytest.approx(clean.press_diff_hpa - hpa(400.0), abs=1e-4)
    assert pitot.press_abs_hpa == clean.press_abs_hpa
    assert pitot.press_diff_hpa == pytest.approx(clean.press_diff_hpa - hpa(300.0), abs=1e-4)


def test_noise_scale_multiplies_the_pitch_error():
    def pitch_errors(scale):
        world = SimWorld(A, 200, seed=2, faults=WorldFaults(noise_scale=scale))
        truth = world.plant.theta_rad.copy()
        return np.asarray(world.sensor_frame().pitch_rad) - truth
    e1, e10 = pitch_errors(1.0), pitch_errors(10.0)
    np.testing.assert_allclose(e10, 10.0 * e1, rtol=1e-4, atol=1e-6)  # float32 on the wire


def test_a_rate_limited_servo_steps_at_most_once_per_interval():
    servo = StepperServo(1, move_interval=4)
    v = servo.run(np.full((64, 1), 0.2))
    steps = np.round(v[:, 0] / STEP_RAD).astype(int)
    assert steps[-1] == 16  # 64 samples, one step every 4
    assert np.all(np.diff(steps) >= 0) and np.all(np.diff(np.flatnonzero(np.diff(np.r_[0, steps]))) == 4)
    nominal = np.round(StepperServo(1).run(np.full((64, 1), 0.2))[:, 0] / STEP_RAD)
    assert nominal[56] == 57 and nominal[-1] == 57  # a step every sample up to 0.2 rad (57 steps), then held


def test_fault_blocks_refuse_what_one_world_cannot_share():
    with pytest.raises(ValueError, match="extra_delay_s"):
        FaultBlocks((WorldFaults(), WorldFaults(extra_delay_s=0.01)), 4)
    with pytest.raises(ValueError, match="divide"):
        FaultBlocks((WorldFaults(), WorldFaults()), 5)


def test_a_model_error_on_the_jsbsim_plant_is_refused():
    from sim_bridge.jsbsim_plant import JsbsimPoint

    with pytest.raises(ValueError, match="linear Delilah model"):
        WorldFaults(h_scale=0.5).plant_model(JsbsimPoint("T38", 15000.0, 0.6), 2, 0)


def test_dryden_intensity_follows_mil_f_8785c():
    # medium/high altitude: the table (light 1e-2, moderate 1e-3, severe 1e-5), L_w = 1750 ft
    assert dryden_intensity("moderate", 7500.0) == (10.1, 1750.0)
    assert dryden_intensity("severe", 15000.0) == (22.1, 1750.0)
    # low altitude: sigma_w = 0.1 W20 (15, 30, 45 kt), L_w = h, here at the model's 1000 ft top
    sigma, scale = dryden_intensity("light", 0.0)
    assert sigma == pytest.approx(0.1 * 15.0 * 1.6878099) and scale == 1000.0
    with pytest.raises(ValueError, match="turbulence must be one of"):
        dryden_intensity("extreme", 1000.0)


def test_dryden_records_have_the_intensity_and_correlation_of_the_spectrum():
    gust = DrydenGust("moderate", 15000.0, 800.0, 600.0, n_runs=8, seed=5)
    series = gust._series
    assert series.std() == pytest.approx(8.0, rel=0.05)  # sigma_w at 15,000 ft
    # Dryden w: R(xi) = sigma^2 exp(-xi/L) (1 - xi/(2L)), xi = V t: 0.54 at 0.4 L, 0.04 at 1.6 L
    tau_s, x = 1750.0 / 800.0, series - series.mean(axis=1, keepdims=True)

    def rho(lag_s):
        k = round(lag_s * 512)
        return float(np.mean(x[:, :-k] * x[:, k:]) / np.mean(x * x))
    assert 0.45 < rho(0.4 * tau_s) < 0.62
    assert abs(rho(1.6 * tau_s) - 0.04) < 0.1
    assert np.array_equal(gust(1.0), series[:, 512]) and gust(0.0).shape == (8,)
