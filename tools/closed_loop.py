"""The closed loop in one process: one run, or N Monte Carlo runs vectorised over a run axis.

Each frame: the world measures, the flight computer's pitch loop commands, the
command is encoded and decoded exactly as HIL_ACTUATOR_CONTROLS carries it, and
the world advances 1/64 s. The same seed gives identical results; a single run
gives the same bits as the lockstep run over UDP.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autopilot.core.scenario import PAPER, Scenario
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.differentiator import RobustDifferentiator
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.loop.rate_estimate import PitchRateEstimator
from autopilot.loop.scheduler import GainSchedule
from autopilot.params import ParamTable
from autopilot.wire.frames import ActuatorCommand
from sim_bridge.disturbances import no_gust
from sim_bridge.envelope import FlightPoint
from sim_bridge.faults import NOMINAL, WorldFaults
from sim_bridge.world import SimWorld
from tools.metrics import WINDOW_S, Metrics, compute_metrics


@dataclass(frozen=True)
class RunResult:
    """Traces as (runs, frames) arrays at the frame instants, plus the metrics."""

    point: FlightPoint
    scenario: Scenario
    time_s: np.ndarray
    theta_rad: np.ndarray
    q_rad_s: np.ndarray
    theta_c_rad: np.ndarray
    dtheta_c_rad_s: np.ndarray
    """The command's own rate (the truth)."""
    q_used_rad_s: np.ndarray
    """The pitch rate the law was given: the rate sensor's, or the estimate without rate sensors."""
    dtheta_c_used_rad_s: np.ndarray
    """The command rate the law was given: dtheta_c_rad_s, or its estimate without rate sensors."""
    u_rad: np.ndarray
    v_rad: np.ndarray
    sigma: np.ndarray
    """The law's sliding variable (``ControlStatus.sigma``, eq. (12)); NaN where not engaged."""
    x: np.ndarray
    metrics: Metrics | None
    """None when the run ends before the metric window (t in [5, 10] s) begins."""


def run_closed_loop(point: FlightPoint, *, runs: int = 1, seed: int = 0, controller: str = "hybrid",
                    noise: str = "paper-mc", bias_rad_s2: float = 0.0,
                    gust: Callable[[float], float] = no_gust, rate_sensors: bool = True,
                    scenario: Scenario = PAPER, params: ParamTable | None = None,
                    on_frame: Callable[[int, int], None] | None = None,
                    rate_estimator: Callable[[], PitchRateEstimator] | PitchRateEstimator | None = None,
                    command_differentiator: Callable[[], RobustDifferentiator] | None = None,
                    schedule: GainSchedule | None = None,
                    faults: WorldFaults | tuple[WorldFaults, ...] = NOMINAL) -> RunResult:
    """Fly ``scenario`` at ``point`` for ``runs`` parallel runs and return traces and metrics.

    ``rate_estimator`` (with ``rate_sensors=False`` only): the q estimator the loop steps in
    place of its default differentiator, a zero-argument factory (called once, so the flight
    starts from fresh state) or an instance (the loop resets it). ``command_differentiator``
    likewise: a factory of the differentiator of theta_c (default: first order, implicit).
    ``schedule``: the flight computer's K1, K2 schedule (default: the paper's fits). ``faults``:
    the world's model error and sensor and servo faults (``sim_bridge/faults.py``; a tuple: one
    per equal block of runs). ``gust`` may return an (n_runs,) array, one value per run
    (``DrydenGust``); ``bias_rad_s2`` may be one value per run.
    """
    if (rate_estimator is not None or command_differentiator is not None) and rate_sensors:
        raise ValueError("rate_estimator and command_differentiator replace the rate sensors: "
                         "give them with rate_sensors=False")
    estimator = rate_estimator() if callable(rate_estimator) else rate_estimator
    world = SimWorld(point, runs, noise, seed, bias_rad_s2, gust,
                     np.broadcast_to(scenario.initial_state(), (runs, 5)), faults=faults)
    loop = PitchLoop(params, controller, make_profile(scenario.profile), rate_sensors, estimator,
                     None if command_differentiator is None else command_differentiator(), schedule)
    n = scenario.n_frames
    theta_c = np.zeros((runs, n + 1))
    dtheta_c = np.zeros((runs, n + 1))
    q_used = np.zeros((runs, n + 1))
    dtheta_c_used = np.zeros((runs, n + 1))
    u_cmd = np.zeros((runs, n + 1))
    sigma = np.full((runs, n + 1), np.nan)
    for k in range(n + 1):
        frame = world.sensor_frame()
        command = loop.step(frame, scenario.engaged(frame.time_s))
        s = loop.status
        theta_c[:, k] = s.theta_c_rad
        dtheta_c[:, k] = s.dtheta_c_rad_s
        q_used[:, k] = s.q_rad_s
        dtheta_c_used[:, k] = s.dtheta_c_used_rad_s
        u_cmd[:, k] = command.u_rad
        if s.controller is not None:
            sigma[:, k] = s.controller.sigma
        if k < n:
            world.advance(ActuatorCommand.from_controls(*command.to_controls()))
        if on_frame is not None:
            on_frame(k, n)
    log = world.log.arrays()
    # Before engagement theta_c is the measured pitch: no tracking error is defined there.
    metrics = None
    if log["time_s"][-1] >= WINDOW_S[0]:
        metrics = compute_metrics(log["time_s"], log["theta_rad"], theta_c, log["q_rad_s"], dtheta_c,
                                  log["v_rad"], scenario.engage_s)
    return RunResult(point, scenario, log["time_s"], log["theta_rad"], log["q_rad_s"], theta_c,
                     dtheta_c, q_used, dtheta_c_used, u_cmd, log["v_rad"], sigma, log["x"], metrics)
