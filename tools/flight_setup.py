"""``FlightSetup``: what to fly, resolved once, for every way of flying it.

One value holds the plant point, the law and its rate sensors, the gain schedule (read and
checked once), the parameter table, the scenario, the sensor noise and its seed, and the
world's disturbances (bias, gust, faults). ``from_args`` builds it from the shared command-line
options; ``fly`` flies it in-process; ``sim_argv`` and ``autopilot_argv`` are the two processes'
options that fly the same flight over a link (``tools/demo.py``), bit for bit.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from autopilot.core.scenario import Scenario
from autopilot.loop.scheduler import GainSchedule, load_schedule
from autopilot.params import ParamTable, schedule_specs
from autopilot.vehicle.param_file import flight_params
from sim_bridge.disturbances import OneMinusCosineGust, gust_argv, gust_from_args, no_gust
from sim_bridge.faults import NOMINAL, WorldFaults, fault_argv, faults_from_args
from sim_bridge.plant_choice import PlantPoint, check_bias, plant_argv, plant_name, point_from_args
from tools.closed_loop import RunResult, run_closed_loop
from tools.schedule_choice import check_schedule_airframe, plant_schedule, schedule_choice


@dataclass(frozen=True)
class FlightSetup:
    point: PlantPoint
    law: str = "hybrid"
    rate_sensors: bool = True
    schedule_name: str = ""
    """A shipped schedule's name or a ``pitchloop design`` file ("": the plant's own)."""
    params: ParamTable = field(default_factory=ParamTable)
    scenario: Scenario = field(default_factory=Scenario)
    noise: str = "paper-mc"
    seed: int = 0
    bias_rad_s2: float = 0.0
    gust: OneMinusCosineGust | None = None
    faults: WorldFaults = NOMINAL
    schedule: GainSchedule | None = field(default=None, repr=False, compare=False)
    """The schedule ``schedule_name`` names, loaded once (``__post_init__``; ``dataclasses.replace``
    for another point of the same airframe keeps it)."""

    def __post_init__(self) -> None:
        name = self.schedule_name or plant_schedule(self.point)
        object.__setattr__(self, "schedule_name", name)
        check_schedule_airframe(name, self.point)
        check_bias(plant_name(self.point), self.bias_rad_s2)
        if self.schedule is None:
            object.__setattr__(self, "schedule", load_schedule(name))

    @classmethod
    def from_args(cls, args: argparse.Namespace, point: PlantPoint | None = None) -> FlightSetup:
        """The setup the shared options describe (plant, schedule, law, parameters, scenario, noise,
        disturbances): the one place options become a flight. The parameter table is the schedule
        file's airframe defaults under ``--params`` and the ``--param`` overrides. ``point``: for a
        command that flies many (the envelope), the first of them."""
        point = point_from_args(args) if point is None else point
        schedule = schedule_choice(args)
        params = flight_params(getattr(args, "params", None), getattr(args, "param", None), schedule_specs(schedule),
                               schedule, check_region=not getattr(args, "allow_unvalidated", False))[0]
        gust = gust_from_args(args)
        return cls(point, law=args.controller, rate_sensors=not args.no_rate_sensors, schedule_name=schedule,
                   params=params, scenario=Scenario(profile=getattr(args, "profile", "paper"),
                                                    duration_s=args.duration),
                   noise=args.noise, seed=args.seed, bias_rad_s2=args.bias,
                   gust=None if gust is no_gust else gust, faults=faults_from_args(args))

    def fly(self, runs: int = 1, on_frame=None) -> RunResult:
        """Fly the setup in-process, ``runs`` Monte Carlo runs at once."""
        return run_closed_loop(self.point, runs=runs, seed=self.seed, controller=self.law, noise=self.noise,
                               bias_rad_s2=self.bias_rad_s2, gust=self.gust or no_gust,
                               rate_sensors=self.rate_sensors, scenario=self.scenario, params=self.params,
                               on_frame=on_frame, schedule=self.schedule, faults=self.faults)

    def sim_argv(self) -> list[str]:
        """``pitchloop sim``'s options for this flight's world (``repr`` keeps every float's bits)."""
        return [*plant_argv(self.point), "--seed", str(self.seed), "--noise", self.noise,
                "--bias", repr(self.bias_rad_s2), "--duration", repr(self.scenario.duration_s),
                *gust_argv(self.gust), *fault_argv(self.faults)]

    def autopilot_argv(self) -> list[str]:
        """``pitchloop autopilot``'s options for this flight's law and schedule; the parameter table
        goes in a file (the demo writes it as the autopilot's store)."""
        argv = ["--controller", self.law, "--schedule", self.schedule_name, "--profile", self.scenario.profile]
        return argv if self.rate_sensors else [*argv, "--no-rate-sensors"]
