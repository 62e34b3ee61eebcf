"""What a faulty world does differently: the plant's own model, sensor errors, a weaker servo.

``WorldFaults`` is what the robustness campaign varies; nominal values give the nominal world
to the bit.
Details: docs/design_notes.md, section "Module notes: sim_bridge/faults.py".
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from autopilot.core.validation import require_in_range
from sim_bridge.envelope import FlightPoint
from sim_bridge.sensors import Q_DELAY_S, THETA_DELAY_S, Sensors
from sim_bridge.servo import STEP_RAD, STOP_SAMPLES, StepperServo

AERODYNAMIC_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (4, 0), (4, 1), (4, 2), (4, 3), (4, 4))
"""(row, column) of G, 0-based, that ``g_spread`` perturbs."""


@dataclass(frozen=True)
class WorldFaults:
    h_scale: float = 1.0
    g_spread: float = 0.0
    extra_delay_s: float = 0.0
    noise_scale: float = 1.0
    static_bias_pa: float = 0.0
    pitot_bias_pa: float = 0.0
    servo_step_scale: float = 1.0
    servo_stop_scale: float = 1.0
    servo_move_interval: int = 1

    def __post_init__(self) -> None:
        require_in_range("h_scale", self.h_scale, 0.05, 20.0)
        require_in_range("g_spread", self.g_spread, 0.0, 0.9)
        require_in_range("extra_delay_s", self.extra_delay_s, 0.0, 0.4, "s")
        require_in_range("servo_step_scale", self.servo_step_scale, 0.1, 20.0)
        require_in_range("servo_stop_scale", self.servo_stop_scale, 0.0, 100.0)
        require_in_range("servo_move_interval", self.servo_move_interval, 1, 10_000)
        if self.servo_move_interval != int(self.servo_move_interval):
            raise ValueError(f"servo_move_interval must be a whole number of samples, got {self.servo_move_interval!r}")

    @property
    def changes_model(self) -> bool:
        return self.h_scale != 1.0 or self.g_spread != 0.0

    def plant_model(self, point, n_runs: int, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-run (G, H) of the faulty plant, or None for the point's own model."""
        if not self.changes_model:
            return None
        if not isinstance(point, FlightPoint):
            raise ValueError(f"{point.id}: a model error (H scale, G spread) needs a linear Delilah model; "
                             "JSBSim flies its own aerodynamics")
        G, H = (m.copy() for m in _point_model(point, n_runs))
        H *= self.h_scale
        if self.g_spread:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
            rows, cols = zip(*AERODYNAMIC_ENTRIES, strict=True)
            G[:, rows, cols] *= 1.0 + rng.uniform(-self.g_spread, self.g_spread, (n_runs, len(rows)))
        return G, H

    def servo(self, n_runs: int) -> StepperServo:
        return StepperServo(n_runs, STEP_RAD * self.servo_step_scale, round(STOP_SAMPLES * self.servo_stop_scale),
                            move_interval=int(self.servo_move_interval))


NOMINAL = WorldFaults()
FAULT_NAMES = tuple(f.name for f in fields(WorldFaults))


def faults_from_items(items) -> WorldFaults:
    """The ``WorldFaults`` of (NAME, VALUE) pairs, the last of a name winning (ValueError for a value
    out of its range); ``servo_move_interval`` is a whole number when its value is one."""
    items = dict(items or [])
    if "servo_move_interval" in items:
        items["servo_move_interval"] = int(items["servo_move_interval"]) if float(
            items["servo_move_interval"]).is_integer() else items["servo_move_interval"]
    return replace(NOMINAL, **items)


def fault_argv(faults: WorldFaults) -> list[str]:
    """The ``--fault`` options of the fields that differ from nominal (``repr`` keeps every float's bits)."""
    return [arg for f in fields(WorldFaults) if getattr(faults, f.name) != getattr(NOMINAL, f.name)
            for arg in ("--fault", f"{f.name}={getattr(faults, f.name)!r}")]


def _point_model(point: FlightPoint, n_runs: int) -> tuple[np.ndarray, np.ndarray]:
    """The point's own (G, H), as read-only (n_runs, 5, 5) and (n_runs, 5) views."""
    return (np.broadcast_to(np.asarray(point.G, dtype=np.float64), (n_runs, 5, 5)),
            np.broadcast_to(np.asarray(point.H, dtype=np.float64), (n_runs, 5)))

SHARED_FIELDS = ("extra_delay_s", "servo_step_scale", "servo_stop_scale", "servo_move_interval")
"""Faults every block of one world must share: the sensors' delay line and the servo are one object."""


class FaultBlocks:
    """The faults of a world whose runs are equal blocks, one ``WorldFaults`` each.

    Block i is runs [i m, (i + 1) m), m = n_runs / blocks: its model error is drawn, and its noise
    records are, as in a world of m runs with the same seed, so a block flies what that world would
    (``tools/campaign_grid.py`` flies several cells in one world: numpy's per-call cost is most of a
    small world's). The delay and the servo are one per world (``SHARED_FIELDS``).
    """

    def __init__(self, blocks: WorldFaults | tuple[WorldFaults, ...], n_runs: int) -> None:
        self.blocks = blocks if isinstance(blocks, tuple) else (blocks,)
        if not self.blocks or n_runs % len(self.blocks):
            raise ValueError(f"{len(self.blocks)} fault blocks do not divide {n_runs} runs")
        for name in SHARED_FIELDS:
            if len({getattr(b, name) for b in self.blocks}) > 1:
                raise ValueError(f"fault blocks of one world must share {name}")
        self.n_runs = n_runs
        self.block_runs = n_runs // len(self.blocks)

    def plant_model(self, point, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-run (G, H) of every block (the point's own for a block without model error), or None."""
        if not any(b.changes_model for b in self.blocks):
            return None
        m = self.block_runs
        parts = [b.plant_model(point, m, seed) or _point_model(point, m) for b in self.blocks]
        return np.concatenate([g for g, _ in parts]), np.concatenate([h for _, h in parts])

    def sensors(self, noise: str, seed: int) -> Sensors:
        """One Sensors for every block: a fault all blocks share as a float (so a one-run world keeps
        its float path), else one value per run."""
        def per_run(name: str):
            values = [getattr(b, name) for b in self.blocks]
            return values[0] if len(set(values)) == 1 else np.repeat(np.array(values, dtype=np.float64),
                                                                     self.block_runs)
        delay_s = self.blocks[0].extra_delay_s
        return Sensors(self.n_runs, noise, seed, THETA_DELAY_S + delay_s, Q_DELAY_S + delay_s,
                       per_run("noise_scale"), per_run("static_bias_pa"), per_run("pitot_bias_pa"),
                       noise_blocks=len(self.blocks))

    def servo(self) -> StepperServo:
        return self.blocks[0].servo(self.n_runs)
