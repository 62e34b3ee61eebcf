"""The parameter table: every tunable of the flight computer, declared once.

The controller, the MAVLink parameter protocol, config overrides on the command
line and ``docs/parameters.md`` all read this one table. Names are at most 16
characters (MAVLink param_id). Paper symbols and equations are given per entry.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from autopilot.core.validation import require_in_range
from autopilot.loop.scheduler import read_schedule_file
from autopilot.param_region import region_violation


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    unit: str
    description: str
    group: str = "pitch"
    integer: bool = False
    per_airframe: bool = False
    """Its range depends on the airframe (a gain no schedule normalises, the PID's): an airframe
    file may give it any range of non-negative values. Otherwise only a narrower one."""
    title: str = ""
    """A short human name (ArduPilot's ``@DisplayName``): ground stations show it beside the name."""
    values: tuple[tuple[int, str], ...] = ()
    """The meaning of each allowed value of an enumerated integer (ArduPilot's ``@Values``)."""


_P = ParamSpec
# Flight-parameter ranges (all but FS_*) are measured, not chosen: `python -m bench.param_ranges`
# flies each one from its default at points a and b until a run diverges or the RMS error doubles,
# puts each end 80 % of the way (log scale) to that limit where the RMS error stays <= 1.5 x nominal
# at four envelope points, and checks coupled pairs and a Latin hypercube of combinations
# (docs/param_ranges.json, "How the ranges were found" in docs/parameters.md).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- hybrid 2-sliding pitch controller, eqs. (12)-(18)
    _P("PTCH_LAMBDA", 7.0, 4.1, 10.0, "1/s", "Lambda in sigma = Lambda*(theta-theta_c) + (q-dtheta_c), eq. (12), (16)", title="Sliding-surface slope"),
    _P("PTCH_ST_LAMBDA", 0.02, 0.013, 0.069, "", "lambda, gain of the continuous super-twisting term in u_func, eq. (14), (16)", title="Super-twisting gain"),
    _P("PTCH_MU", 0.05, 0.01, 0.23, "s", "mu, rate-error feedback in u_func, eq. (14), (16)", title="Rate-error feedback"),
    _P("PTCH_R1_B0", 0.01, 0.0, 0.049, "1/s", "beta01 in r1 = beta01 + min[beta11, max(beta21, gamma1|sigma|)], eq. (15), (17)", title="r1 constant term"),
    _P("PTCH_R1_B1", 0.25, 0.025, 2.0, "1/s", "beta11, upper bound of the sigma-dependent part of r1, eq. (17)", title="r1 upper bound"),
    _P("PTCH_R1_B2", 0.03, 0.0, 0.076, "1/s", "beta21, lower bound of the sigma-dependent part of r1, eq. (17)", title="r1 lower bound"),
    _P("PTCH_R1_GAMMA", 4.0, 0.0, 5.6, "1/s", "gamma1, slope of r1 in |sigma|, eq. (17)", title="r1 slope in sigma"),
    _P("PTCH_R2_B0", 0.01, 0.0, 0.091, "1/s", "beta02 in r2 = beta02 + min[beta12, max(beta22, gamma2|sigma|)], eq. (15), (18)", title="r2 constant term"),
    _P("PTCH_R2_B1", 0.18, 0.0, 2.0, "1/s", "beta12, upper bound of the sigma-dependent part of r2, eq. (18)", title="r2 upper bound"),
    _P("PTCH_R2_B2", 0.01, 0.0, 0.082, "1/s", "beta22, lower bound of the sigma-dependent part of r2, eq. (18)", title="r2 lower bound"),
    _P("PTCH_R2_GAMMA", 3.0, 0.0, 28.0, "1/s", "gamma2, slope of r2 in |sigma|, eq. (18)", title="r2 slope in sigma"),
    _P("PTCH_U_MAX", 0.209, 0.046, 0.446, "rad", "U_M, largest admissible control; above it du_dyn/dt = -K2 u, eq. (15)", title="Largest admissible control"),
    _P("PTCH_RELAY_GAIN", 0.05, 0.013, 0.054, "rad", "amplitude/K1 of the relay law u = -K1*gain*sign(sigma), eq. (2)", title="Relay law amplitude"),
    _P("PTCH_K1_SCALE", 1.0, 0.77, 2.4, "", "multiplier on the scheduled K1, eq. (19)", title="K1 schedule multiplier"),
    _P("PTCH_K2_SCALE", 1.0, 0.62, 1.3, "", "multiplier on the scheduled K2, eq. (20)", title="K2 schedule multiplier"),
    # --- pitch command bounds (paper section III)
    _P("PTCH_CMD_MAX", 0.21, 0.0, 0.5, "rad", "bound on |theta_c| (12 deg); engaged beyond it, the bound opens to the measured pitch and closes at PTCH_CMD_RATE (a ramp, not a step)", "command", title="Pitch command limit"),
    _P("PTCH_CMD_RATE", 0.175, 0.0, 1.0, "rad/s", "bound on |dtheta_c/dt|", "command", title="Pitch command rate limit"),
    # --- differentiators for the no-rate-sensor mode (Levant 2003, implicit discretisation)
    _P("DIFF_U_RATE", 1.79, 1.3, 100.0, "rad/s", "bound on abs(du/dt), the servo's top rate (0.2 deg x 512 Hz): times the control power h5 = 44/K1 (eq. 19) it gives the pitch differentiator's L >= abs(d3theta/dt3)", "differentiator", title="Servo rate bound"),
    _P("DIFF_DELAY_S", 0.016, 0.0084, 0.024, "s", "pitch measurement delay the estimated q is carried forward by (q = z1 + delay*z2; the paper's 0.016 s)", "differentiator", title="Pitch measurement delay"),
    _P("DIFF_CMD_L", 0.35, 0.094, 1000.0, "rad/s^2", "L of the command differentiator, a bound on abs(d2theta_c/dt2) (the paper's 0.35)", "differentiator", title="Command differentiator bound"),
    # --- failsafe (flight-computer process)
    _P("FS_TIMEOUT_MS", 100.0, 20.0, 5000.0, "ms", "no good sensor frame for this long (sensor time; wall time too unless the simulator runs in lockstep), or a servo report this old: failsafe, servo neutral", "failsafe", True, title="Failsafe timeout"),
    _P("FS_RECOVER_N", 32.0, 1.0, 6400.0, "frames", "consecutive good sensor frames (no refused frame, no gap over FS_TIMEOUT_MS, servo report fresh) that end a failsafe and re-engage", "failsafe", True, title="Failsafe recovery frames"),
    # --- ArduPilot-style PID baseline (APM_Control AP_PitchController shape)
    _P("PID_TCONST", 0.35, 0.19, 0.51, "s", "time constant: pitch-rate demand = angle error / TCONST", "pid", per_airframe=True, title="PID time constant"),
    _P("PID_RATE_P", 0.2, 0.13, 0.32, "rad/(rad/s)", "rate P gain at the reference airspeed", "pid", per_airframe=True, title="PID rate P gain"),
    _P("PID_RATE_I", 2.0, 1.5, 3.2, "rad/rad", "rate I gain at the reference airspeed", "pid", per_airframe=True, title="PID rate I gain"),
    _P("PID_RATE_D", 0.003, 0.00083, 0.0079, "rad/(rad/s^2)", "rate D gain at the reference airspeed", "pid", per_airframe=True, title="PID rate D gain"),
    _P("PID_RATE_FF", 0.05, 0.0, 0.28, "rad/(rad/s)", "rate feed-forward at the reference airspeed", "pid", per_airframe=True, title="PID rate feed-forward"),
    _P("PID_IMAX", 0.1, 0.029, 0.446, "rad", "integrator limit", "pid", per_airframe=True, title="PID integrator limit"),
    _P("PID_REF_EAS", 204.2, 160.0, 230.0, "m/s", "reference equivalent airspeed of the gains (airspeed scaling)", "pid", per_airframe=True, title="PID reference airspeed"),
    _P("PID_SCALE_MIN", 0.2, 0.05, 1.0, "", "lower limit of the airspeed scaler", "pid", per_airframe=True, title="Airspeed scaler minimum"),
    _P("PID_SCALE_MAX", 2.0, 1.6, 3.5, "", "upper limit of the airspeed scaler", "pid", per_airframe=True, title="Airspeed scaler maximum"),
    # --- loss-of-control watchdog (autopilot/loop/watchdog.py; defaults measured in docs/watchdog.md)
    _P("WD_ENABLE", 1.0, 0.0, 1.0, "", "1: the loss-of-control watchdog may trip the loop to LOST_CONTROL; 0: off", "watchdog", True, title="Watchdog enable", values=((0, "Disabled"), (1, "Enabled"))),
    _P("WD_ERR_MAX", 0.174533, 0.01, 3.15, "rad", "bound on abs(theta - theta_c) once WD_ALLOW_MS has passed since engagement (10 deg: loss of control; nominal worst 8.5 deg, twisting law in a 30 ft/s gust, docs/watchdog.md)", "watchdog", title="Watchdog pitch-error bound"),
    _P("WD_PITCH_MAX", 0.523599, 0.05, 1.571, "rad", "bound on abs(theta) while engaged (30 deg: beyond it the small-perturbation models the law is designed on no longer hold; nominal worst 17.1 deg, docs/watchdog.md)", "watchdog", title="Watchdog pitch bound"),
    _P("WD_RMS_MAX", 0.087266, 0.005, 3.15, "rad", "bound on the RMS of theta - theta_c over WD_RMS_TAU_MS (exponentially weighted, counted from the end of WD_ALLOW_MS), on the WD_TIME_MS timer: a sustained oscillation (5 deg; nominal worst 4.3 deg, twisting law in a 30 ft/s gust, docs/watchdog.md)", "watchdog", title="Watchdog oscillation bound"),
    _P("WD_RMS_TAU_MS", 2000.0, 100.0, 60000.0, "ms", "time constant of the RMS pitch error WD_RMS_MAX bounds (the window an oscillation is measured over)", "watchdog", True, title="Watchdog oscillation window"),
    _P("WD_ALLOW_MS", 2000.0, 0.0, 60000.0, "ms", "convergence allowance: sensor time after engagement before WD_ERR_MAX counts (nominal worst error inside it 3.8 deg, docs/watchdog.md)", "watchdog", True, title="Watchdog convergence allowance"),
    _P("WD_TIME_MS", 500.0, 0.0, 10000.0, "ms", "sensor time a bound must stay exceeded (leaky timer) before the watchdog trips", "watchdog", True, title="Watchdog trip time"),
)
PARAM_BY_NAME: dict[str, ParamSpec] = {p.name: p for p in PARAM_SPECS}
PARAM_GROUP_TITLES: dict[str, str] = {
    "pitch": "Hybrid 2-sliding pitch controller", "command": "Pitch command bounds",
    "differentiator": "Differentiators (no rate sensor)", "failsafe": "Failsafe",
    "pid": "PID baseline", "watchdog": "Loss-of-control watchdog"}
"""A ground station's heading for each ``ParamSpec.group``."""
FLIGHT_PARAM_NAMES: tuple[str, ...] = tuple(p.name for p in PARAM_SPECS
                                        if p.group in ("pitch", "command", "differentiator", "pid"))
"""The parameters that shape the flight, whose ranges bench/param_ranges.py measures (not failsafe or watchdog)."""
assert all(len(p.name) <= 16 and p.title and p.group in PARAM_GROUP_TITLES for p in PARAM_SPECS)


def whole_number(value: float) -> float:
    """An integer parameter's value as ArduPilot stores a float sent for it (``AP_Param::set_float``):
    0.01 added away from zero, then truncated, so 150.4 -> 150, 149.999 -> 150, -2.5 -> -2.

    Truncation, not rounding to nearest, because that is what an ArduPilot user's ground station
    has always seen; the 0.01 absorbs float32 error in a value that was meant to be whole.
    """
    v = float(value)
    if not math.isfinite(v):
        return v
    return float(math.trunc(v + math.copysign(0.01, v)))


def airframe_specs(entries: Mapping[str, Mapping[str, float]] | None) -> dict[str, ParamSpec]:
    """An airframe's own defaults and ranges, replacing the table's (Delilah's) for those names.

    ``entries`` maps a name to {"default", "lo", "hi"}, as a schedule file's ``"params"``
    holds them (``pitchloop design``; tuned sets: ``pitchloop tune --aircraft``): a PID tuned for a T-38 needs
    rate gains a tenth of Delilah's control power calls for, outside Delilah's measured
    ranges. As ArduPilot's SITL models carry their own default parameter files.

    What a file may change is bounded: only the flight parameters (not failsafe or watchdog);
    a scheduled law's parameter only within Delilah's measured range (those ranges hold for
    any airframe the schedule normalises); a PID gain, which no schedule normalises, to any
    range of non-negative values; an integer parameter only to whole numbers.
    """
    if entries is None:
        return {}
    if not isinstance(entries, Mapping):
        raise ValueError(f"airframe parameters: \"params\" must be an object of NAME: {{default, lo, hi}}, "
                         f"got {type(entries).__name__}")
    out: dict[str, ParamSpec] = {}
    for name, entry in entries.items():
        base = PARAM_BY_NAME.get(str(name).upper())
        if base is None:
            raise ValueError(f"airframe parameters: unknown parameter {name!r}")
        if base.name not in FLIGHT_PARAM_NAMES:
            raise ValueError(f"airframe parameters: {base.name} ({base.group}) is not the airframe's to set")
        try:
            lo, hi = float(entry["lo"]), float(entry["hi"])
            default = float(entry["default"])
        except (KeyError, TypeError, ValueError, OverflowError):
            raise ValueError(f"airframe parameters: {base.name} needs numeric default, lo and hi") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= default <= hi):
            raise ValueError(f"airframe parameters: {base.name} needs finite lo <= default <= hi, "
                             f"got {lo!r} <= {default!r} <= {hi!r}")
        if base.per_airframe and lo < 0.0:
            raise ValueError(f"airframe parameters: {base.name} cannot be negative (lo {lo:g})")
        if not base.per_airframe and not (base.lo <= lo and hi <= base.hi):
            raise ValueError(f"airframe parameters: {base.name}'s range [{lo:g}, {hi:g}] must lie within its "
                             f"measured [{base.lo:g}, {base.hi:g}] {base.unit}")
        if base.integer and any(v != round(v) for v in (lo, hi, default)):
            raise ValueError(f"airframe parameters: {base.name} is a whole number, got {default!r} in "
                             f"[{lo!r}, {hi!r}]")
        out[base.name] = dataclasses.replace(base, default=default, lo=lo, hi=hi)
    return out


def schedule_specs(schedule: str | Path) -> dict[str, ParamSpec]:
    """The parameter defaults and ranges a schedule file carries for its airframe (none for the paper's)."""
    data = read_schedule_file(schedule)
    return airframe_specs(None if data is None else data.get("params"))


class ParamTable(Mapping[str, float]):
    """Current values of the table, validated on every write.

    ``version`` increases on each accepted change so consumers can refresh cached
    copies cheaply at their next frame (a PARAM_SET takes effect on the next frame).
    ``specs`` replaces the defaults and ranges of some entries (``airframe_specs``).
    ``check_region``: every value in its range is not enough; each law's parameters together
    must lie in the validated region (``autopilot/param_region.py``). ``overrides`` are judged
    as one combination; a change from then on, as the combination it makes. False (the command
    line's ``--allow-unvalidated``) flies any combination of in-range values.
    """

    def __init__(self, overrides: Mapping[str, float] | None = None,
                 specs: Mapping[str, ParamSpec] | None = None, *, check_region: bool = True) -> None:
        self._specs = {**PARAM_BY_NAME, **(specs or {})}
        self._values = {p.name: float(self._specs[p.name].default) for p in PARAM_SPECS}
        self.version = 0
        self.check_region = False
        for name, value in (overrides or {}).items():
            self.set(name, value)
        self.check_region = check_region
        why = self.region_violation(self._values)
        if why:
            raise ValueError(why)

    def region_violation(self, values: Mapping[str, float]) -> str:
        """Why ``values`` would be refused as a combination ("" if accepted, or not checked)."""
        if not self.check_region:
            return ""
        return region_violation(values, self._specs, PARAM_BY_NAME)

    def spec(self, name: str) -> ParamSpec:
        """The entry's declaration as this table holds it (an airframe's range where it has one)."""
        return self._specs[name.upper()]

    def set(self, name: str, value: float) -> float:
        """Validate and store; raise KeyError for an unknown name, ValueError if out of range.

        An integer parameter takes the whole number ``whole_number`` makes of ``value`` (as
        ArduPilot does), and that is what is range checked, stored and returned."""
        spec = self._specs.get(name.upper())
        if spec is None:
            raise KeyError(f"unknown parameter {name!r}")
        if spec.integer:
            with contextlib.suppress(TypeError, ValueError):  # not a number: the range check says so
                value = whole_number(float(value))
        v = require_in_range(spec.name, value, spec.lo, spec.hi, spec.unit)
        if self._values[spec.name] != v:
            why = self.region_violation({**self._values, spec.name: v})
            if why:
                raise ValueError(f"{spec.name} {v:g}: {why}")
            self._values[spec.name] = v
            self.version += 1
        return v

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def index(self, name: str) -> int:
        return list(self._values).index(name)


def parse_overrides(items: list[str] | None, specs: Mapping[str, ParamSpec] | None = None) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` from the command line into a dict, each value within its range
    (``specs``: an airframe's ranges, as ``ParamTable`` takes them)."""
    table = {**PARAM_BY_NAME, **(specs or {})}
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"parameter override must be NAME=VALUE, got {item!r}")
        spec = table.get(name.strip().upper())
        if spec is None:
            raise ValueError(f"unknown parameter {name.strip()!r}")
        out[spec.name] = require_in_range(spec.name, value, spec.lo, spec.hi, spec.unit)
    return out
