"""The one interface every pitch law has: what it is given, what it reports, how it is stepped
(``law.step(inputs, dt_s) -> u_rad`` with one ``ControlInputs``, one ``ControlStatus`` left in
``law.status``), so the loop, telemetry, monitor and replay never ask which law wrote it.
Details: docs/equations.md, section "Module notes: autopilot/laws/base.py".
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from autopilot.core.air_data import AirData
from autopilot.loop.scheduler import ScheduledGains
from autopilot.params import ParamTable


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class ControlInputs:
    """Everything a law may use at the sample t_i; each law reads what it needs."""

    theta_rad: object
    q_rad_s: object
    """Pitch rate, measured or estimated (the loop decides which)."""
    theta_c_rad: object
    dtheta_c_rad_s: object
    air: AirData
    """Air data: the PID's airspeed scaler reads the equivalent airspeed."""
    gains: ScheduledGains
    """The gain schedule (19)-(20): the sliding laws read K1, K2."""


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class ControlStatus:
    """What a law decided at t_i, one type for every law (ArduPilot's ``AP_PIDInfo``)."""

    u_rad: object
    """The command u(t_i) [rad], positive nose up: what ``step`` returned."""
    du_dt_rad_s: object
    """du/dt over [t_i, t_{i+1}) [rad/s]: u ramps at this rate until the next sample
    (eq. (15)'s du_dyn/dt); 0 for laws that hold u (relay, PID)."""
    sigma: object
    """The sliding variable Lambda (theta - theta_c) + (q - dtheta_c) [rad/s], eq. (12), that
    the law drives to zero. The PID's angle loop makes the same variable with
    Lambda = 1/PID_TCONST: sigma = q - rate_dem, minus its rate error."""
    dsigma: object
    """sigma_i - sigma_{i-1} [rad/s]; 0 at the first step after ``reset``."""
    term_names: tuple[str, ...]
    """The names of the law's own quantities, one tuple per law (NAMED_VALUE_FLOAT names, at
    most 10 characters): the sliding laws ``sigma``, ``u_func``, ``u_dyn`` (eq. (13): u =
    u_func + u_dyn); the PID ``rate_dem``, ``rate_err``, ``pid_p``, ``pid_i``, ``pid_d``,
    ``pid_ff``, ``scaler``."""
    term_values: tuple
    """Their values, in the same order."""

    @property
    def terms(self) -> dict[str, object]:
        """The law's own quantities by name. Made when read: telemetry reads them at 10 Hz,
        the loop writes a status every frame (docs/benchmarks.md)."""
        return dict(zip(self.term_names, self.term_values, strict=True))


class PitchLaw(ABC):
    """A pitch law: ``reset()``, ``step(inputs, dt_s) -> u_rad``, and ``status`` after each step.

    Parameters are read from the shared ``ParamTable``, so a ground station's PARAM_SET
    takes effect on the next step.
    """

    name: ClassVar[str]
    """The name the flight computer, ``--controller`` and the registry know the law by."""
    region_group: ClassVar[str]
    """The group of the validated region (``autopilot/param_region.json``) its flight parameters are in."""

    def __init__(self, params: ParamTable | None = None) -> None:
        self.params = params if params is not None else ParamTable()
        self.status: ControlStatus | None = None
        """None until the first step after ``reset``."""
        self.reset()

    @abstractmethod
    def reset(self) -> None:
        """Forget the law's memory: the next step is a bumpless start (engagement)."""

    @abstractmethod
    def step(self, inputs: ControlInputs, dt_s: float):
        """Command u(t_i) [rad] for the sample ``inputs``.

        ``dt_s`` is the sample period, in [1e-6, 1] s (else ValueError): the sliding laws advance
        u_dyn over it to the next sample, the PID integrates and differentiates over it.
        """
