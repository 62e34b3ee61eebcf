"""``FlightSetup``: what to fly, resolved once (plant, law, schedule, parameters, scenario, noise, disturbances),
for every way of flying it: ``fly`` in process, ``fly_blocks`` for cells of one world side by side (the
campaign, the tuner), ``sim_argv``/``autopilot_argv`` for the demo's two processes, bit for bit. The command
line builds one in ``tools/cli/options.py``, the campaign in ``tools/campaign_grid.setup_of``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.loop.scheduler import GainSchedule, load_schedule
from autopilot.params import ParamTable
from sim_bridge.disturbances import BlockGust, DrydenGust, OneMinusCosineGust, gust_argv, no_gust
from sim_bridge.faults import NOMINAL, SHARED_FIELDS, WorldFaults, fault_argv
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
    turbulence: str | None = None
    """Dryden turbulence (light, moderate, severe): one record per run, from the seed's own stream."""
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
        return fly_blocks((self,), runs, on_frame)

    def gust_model(self, runs: int) -> Callable:
        """The vertical gust of the world, as ``SimWorld`` takes it: the 1-cosine gust, ``runs`` Dryden
        records (their own stream: not the sensors' (seed) nor the model error's), or none."""
        if self.gust is not None:
            return self.gust
        if self.turbulence is not None:
            return DrydenGust(self.turbulence, self.point.altitude_ft, self.point.airspeed_ft_s,
                              self.scenario.duration_s, runs,
                              np.random.SeedSequence(self.seed, spawn_key=(2,)).generate_state(1)[0])
        return no_gust

    def world_key(self) -> tuple:
        """What setups flown as blocks of one world must share (``fly_blocks``)."""
        params = tuple((name, self.params[name]) for name in self.params)
        return (self.point, self.law, self.rate_sensors, self.schedule_name, params, self.scenario, self.noise,
                self.seed, tuple(getattr(self.faults, f) for f in SHARED_FIELDS))

    def sim_argv(self) -> list[str]:
        """``pitchloop sim``'s options for this flight's world (``repr`` keeps every float's bits)."""
        if self.turbulence is not None:
            raise ValueError("the simulator process flies no Dryden turbulence: fly it in-process")
        return [*plant_argv(self.point), "--seed", str(self.seed), "--noise", self.noise,
                "--bias", repr(self.bias_rad_s2), "--duration", repr(self.scenario.duration_s),
                *gust_argv(self.gust), *fault_argv(self.faults)]

    def autopilot_argv(self) -> list[str]:
        """``pitchloop autopilot``'s options for this flight's law and schedule; the parameter table
        goes in a file (the demo writes it as the autopilot's store)."""
        argv = ["--controller", self.law, "--schedule", self.schedule_name, "--profile", self.scenario.profile]
        return argv if self.rate_sensors else [*argv, "--no-rate-sensors"]


def fly_blocks(setups: Sequence[FlightSetup], runs: int, on_frame=None) -> RunResult:
    """Fly setups that share one world (``FlightSetup.world_key``: the point, law, parameters, scenario,
    noise, seed and the faults a world shares) as equal blocks of ``runs`` runs side by side: block i
    flies what ``setups[i].fly(runs)`` would, each its own bias, gust and faults."""
    first = setups[0]
    if any(s.world_key() != first.world_key() for s in setups[1:]):
        raise ValueError("setups flown as blocks of one world must share its point, law, parameters, scenario, "
                         "noise, seed and shared faults")
    if len(setups) == 1:
        bias, gust, faults = first.bias_rad_s2, first.gust_model(runs), first.faults
    else:
        bias = np.repeat(np.array([s.bias_rad_s2 for s in setups]), runs)
        gusts = [s.gust_model(runs) for s in setups]
        gust = no_gust if all(g is no_gust for g in gusts) else BlockGust(gusts, runs)
        faults = tuple(s.faults for s in setups)
    return run_closed_loop(first.point, runs=runs * len(setups), seed=first.seed, controller=first.law,
                           noise=first.noise, bias_rad_s2=bias, gust=gust, rate_sensors=first.rate_sensors,
                           scenario=first.scenario, params=first.params, on_frame=on_frame,
                           schedule=first.schedule, faults=faults)
