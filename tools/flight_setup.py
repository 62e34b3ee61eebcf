"""``FlightSetup``: what to fly, resolved once, for every way of flying it.

One value holds the plant point, the law and its rate sensors, the gain schedule (read and
checked once), the parameter table, the scenario, the sensor noise and its seed, and the
world's disturbances (bias, gust, faults); ``fly`` flies it in-process; ``sim_argv`` and
``autopilot_argv`` are the two processes' options that fly the same flight over a link
(``tools/demo.py``), bit for bit. The command line builds one in ``tools/cli/options.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autopilot.core.scenario import Scenario
from autopilot.loop.scheduler import GainSchedule, load_schedule
from autopilot.params import ParamTable
from sim_bridge.disturbances import OneMinusCosineGust, gust_argv, no_gust
from sim_bridge.faults import NOMINAL, WorldFaults, fault_argv
from sim_bridge.plant_choice import PlantPoint, check_bias, plant_argv, plant_name
from tools.closed_loop import RunResult, run_closed_loop
from tools.schedule_choice import check_schedule_airframe, plant_schedule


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
