"""A nonlinear 6-DOF airframe on JSBSim behind the same servo, sensors and sim link.

``JsbsimPlant`` has the linear ``Plant``'s interface, so ``SimWorld``, the bridge and the
in-process runner step it unchanged.
Details: docs/jsbsim.md, section "Module notes: sim_bridge/jsbsim_plant.py".
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import numpy as np

from autopilot.core import units
from autopilot.core.air_data import dynamic_pressure_pa
from autopilot.core.atmosphere import isa
from autopilot.core.validation import require_in_range
from autopilot.wire.frames import SERVO_LIMIT_RAD
from sim_bridge.envelope import N_STATES

AIRCRAFT = ("T38",)
"""JSBSim aircraft pitchloop knows how to hold and map (see ``AircraftConfig``)."""
TERRAIN_FT = -10000.0
ALTITUDE_FT = (0.0, 45000.0)
MACH = (0.2, 0.95)


@dataclass(frozen=True)
class AircraftConfig:
    """How pitchloop drives one JSBSim aircraft: control properties and held-axis gains."""

    name: str
    elevator_norm_per_rad: float
    """fcs/elevator-cmd-norm per radian of servo output (negative: nose up is trailing edge up)."""
    throttles: tuple[str, ...]
    aileron_per_rad: float = 1.0
    """Wing leveller: aileron-cmd-norm = -(aileron_per_rad phi + aileron_per_rad_s p)."""
    aileron_per_rad_s: float = 0.3
    rudder_per_rad_s: float = 1.0
    """Yaw damper: rudder-cmd-norm = -rudder_per_rad_s r (on top of the aircraft's own SAS)."""
    throttle_per_mach: float = 5.0
    """Auto-throttle: throttle = trim + throttle_per_mach e_M + integral of throttle_per_mach_s e_M."""
    throttle_per_mach_s: float = 1.0


CONFIGS = {
    "T38": AircraftConfig("T38", -1.0 / SERVO_LIMIT_RAD,
                          ("fcs/throttle-cmd-norm", "fcs/throttle-cmd-norm[1]")),
}


def aircraft_config(name: str) -> AircraftConfig:
    try:
        return CONFIGS[str(name).upper()]
    except KeyError:
        raise ValueError(f"unknown JSBSim aircraft {name!r}; pitchloop flies: {', '.join(AIRCRAFT)}") from None


@dataclass(frozen=True, eq=False)
class JsbsimPoint:
    """A trim condition of a JSBSim aircraft: what ``FlightPoint`` is to the linear plant."""

    aircraft: str
    altitude_ft: float
    mach: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "aircraft", aircraft_config(self.aircraft).name)
        require_in_range("altitude_ft", self.altitude_ft, *ALTITUDE_FT, unit="ft")
        require_in_range("mach", self.mach, *MACH)

    @property
    def id(self) -> str:
        return f"{self.aircraft}-h{self.altitude_ft / 1000.0:04.1f}-m{self.mach * 100:02.0f}"

    @property
    def p_psf(self) -> float:
        """ISA dynamic pressure 0.7 P_s M^2 at the condition [psf]."""
        static_pa = isa(units.ft_to_m(self.altitude_ft)).pressure_pa
        return units.pa_to_psf(dynamic_pressure_pa(static_pa, self.mach))

    @property
    def airspeed_ft_s(self) -> float:
        """ISA true airspeed of the condition [ft/s] (as ``FlightPoint.airspeed_ft_s``)."""
        return units.m_s_to_ft_s(self.mach * isa(units.ft_to_m(self.altitude_ft)).speed_of_sound_m_s)

    @property
    def reconstructed(self) -> bool:
        return False


class JsbsimError(ValueError):
    """JSBSim cannot fly the request: not installed, no such aircraft, no trim."""


def _jsbsim():
    try:
        import jsbsim
    except ImportError as exc:  # pragma: no cover - jsbsim is a dependency
        raise JsbsimError(f"the JSBSim plant needs the jsbsim package ({exc})") from None
    jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
    return jsbsim


@dataclass(frozen=True)
class Trim:
    """The trimmed state and controls JSBSim found for level flight."""

    u_ft_s: float
    w_ft_s: float
    h_ft: float
    theta_rad: float
    alpha_rad: float
    mach: float
    qbar_psf: float
    elevator_trim_norm: float
    throttle_norm: float


class Airframe:
    """One JSBSim instance of an aircraft, trimmed at a point; stepped at ``dt_s``."""

    def __init__(self, point: JsbsimPoint, dt_s: float) -> None:
        jsbsim = _jsbsim()
        self.config = aircraft_config(point.aircraft)
        self.point = point
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir(), None)
        fdm.set_debug_level(0)
        if not fdm.load_model(self.config.name):
            raise JsbsimError(f"JSBSim could not load the aircraft {self.config.name!r}")
        fdm.set_dt(dt_s)
        self.fdm = fdm
        fdm["ic/terrain-elevation-ft"] = TERRAIN_FT
        fdm["ic/h-sl-ft"] = point.altitude_ft
        fdm["ic/mach"] = point.mach
        fdm["ic/gamma-deg"] = 0.0
        fdm["ic/psi-true-deg"] = 0.0
        fdm["ic/phi-deg"] = 0.0
        fdm["gear/gear-cmd-norm"] = 0.0
        fdm["propulsion/set-running"] = -1
        fdm.run_ic()
        try:
            with _c_stdout_silenced():  # JSBSim prints its trim verdicts on the C stdout
                fdm.do_trim(1)  # full trim: level, steady, wings level
        except jsbsim.TrimFailureError:
            raise JsbsimError(f"JSBSim cannot trim the {self.config.name} for level flight at "
                              f"{point.altitude_ft:g} ft, Mach {point.mach:g}") from None
        self.trim = Trim(fdm["velocities/u-fps"], fdm["velocities/w-fps"], fdm["position/h-sl-ft"],
                         fdm["attitude/theta-rad"], fdm["aero/alpha-rad"], fdm["velocities/mach"],
                         fdm["aero/qbar-psf"], fdm["fcs/pitch-trim-cmd-norm"],
                         fdm[self.config.throttles[0]])
        self.held = HeldAxes(self.config, self.trim, fdm)
        # The properties set and read at every servo sample, looked up once: a node's get or set
        # is ``fdm[name]`` without the path lookup (the same double, about a fifth of a frame's time).
        nodes = fdm.get_property_manager()
        self._elevator = nodes.get_node("fcs/elevator-cmd-norm")
        self._wind_down = nodes.get_node("atmosphere/wind-down-fps")
        self._theta = nodes.get_node("attitude/theta-rad")
        self._q = nodes.get_node("velocities/q-rad_sec")
        u, w, h, vt = (nodes.get_node(name).get_double_value for name in (
            "velocities/u-fps", "velocities/w-fps", "position/h-sl-ft", "velocities/vt-fps"))
        self._state_nodes = (u, w, h, self._theta.get_double_value, self._q.get_double_value, vt)

    def set_state(self, x_dev) -> None:
        """Start from the trim plus a paper deviation state [du, dw, dh, dtheta, q] (wings level)."""
        t, fdm = self.trim, self.fdm
        dx = [float(v) for v in x_dev]
        fdm["ic/h-sl-ft"] = t.h_ft + dx[2]
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/theta-rad"] = t.theta_rad + dx[3]
        fdm["ic/psi-true-rad"] = 0.0
        fdm["ic/u-fps"] = t.u_ft_s + dx[0]
        fdm["ic/v-fps"] = 0.0
        fdm["ic/w-fps"] = t.w_ft_s + dx[1]
        fdm["ic/p-rad_sec"] = 0.0
        fdm["ic/q-rad_sec"] = dx[4]
        fdm["ic/r-rad_sec"] = 0.0
        fdm["fcs/elevator-cmd-norm"] = 0.0
        fdm.run_ic()
        self.held.reset()

    def derivatives(self, x_dev, v_rad: float) -> np.ndarray:
        """d/dt of the paper's state [u, w, h, theta, q] at trim + ``x_dev`` with servo output v.

        Evaluated by JSBSim's initialisation pass (the model run with integration held), the
        way its own trim routine evaluates accelerations; the state is left at that point.
        """
        self.set_state(x_dev)
        fdm = self.fdm
        fdm["fcs/elevator-cmd-norm"] = self.config.elevator_norm_per_rad * float(v_rad)
        fdm.run_ic()
        return np.array([fdm["accelerations/udot-ft_sec2"], fdm["accelerations/wdot-ft_sec2"],
                         fdm["velocities/h-dot-fps"], fdm["velocities/thetadot-rad_sec"],
                         fdm["accelerations/qdot-rad_sec2"]])

    def state(self) -> tuple[float, float, float, float, float]:
        """The paper's deviation state [u - u0, w - w0, h - h0, theta - theta0, q]."""
        t = self.trim
        u, w, h, theta, q, _ = self._state_nodes
        return u() - t.u_ft_s, w() - t.w_ft_s, h() - t.h_ft, theta() - t.theta_rad, q()

    def run(self, v_rad, gust_ft_s) -> list[tuple[float, float]]:
        """One frame: the held axes once, then each servo sample; (theta, q) after each."""
        fdm = self.fdm
        self.held.step(self.dt_frame_s(len(v_rad)))
        k = self.config.elevator_norm_per_rad
        set_elevator, set_wind = self._elevator.set_double_value, self._wind_down.set_double_value
        theta, q, step = self._theta.get_double_value, self._q.get_double_value, fdm.run
        out = []
        for v, g in zip(v_rad, gust_ft_s, strict=True):
            set_elevator(k * v)
            set_wind(g)
            step()
            out.append((theta(), q()))
        return out

    def dt_frame_s(self, samples: int) -> float:
        return samples * self.fdm.get_delta_t()

    def air_state(self) -> tuple[float, float]:
        """(altitude above sea level [ft], true airspeed [ft/s])."""
        nodes = self._state_nodes
        return nodes[2](), nodes[5]()


@contextlib.contextmanager
def _c_stdout_silenced():
    """File descriptor 1 to /dev/null for the duration: a command's stdout (a table, JSON) must
    not carry JSBSim's "Sorry, wdot doesn't appear to be trimmable"."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class HeldAxes:
    """The loops that hold what the pitch loop does not fly (the paper tests pitch alone).

    Wing leveller on roll angle and rate, yaw damper on yaw rate, and an auto-throttle that
    holds the trim Mach by proportional plus integral action; stepped once a frame.
    """

    def __init__(self, config: AircraftConfig, trim: Trim, fdm) -> None:
        self.config, self.trim = config, trim
        node = fdm.get_property_manager().get_node  # looked up once, as Airframe's per-sample nodes
        self._phi, self._p, self._r, self._mach = (node(name).get_double_value for name in (
            "attitude/phi-rad", "velocities/p-rad_sec", "velocities/r-rad_sec", "velocities/mach"))
        self._aileron = node("fcs/aileron-cmd-norm").set_double_value
        self._rudder = node("fcs/rudder-cmd-norm").set_double_value
        self._throttles = [node(name).set_double_value for name in config.throttles]
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0

    def step(self, dt_s: float) -> None:
        c = self.config
        self._aileron(_clip(-(c.aileron_per_rad * self._phi() + c.aileron_per_rad_s * self._p()), -1.0, 1.0))
        self._rudder(_clip(-c.rudder_per_rad_s * self._r(), -1.0, 1.0))
        e = self.trim.mach - self._mach()
        unclipped = self.trim.throttle_norm + c.throttle_per_mach * e + self._integral
        throttle = _clip(unclipped, 0.0, 1.0)
        if throttle == unclipped:  # anti-windup: no integration against the stop
            self._integral += c.throttle_per_mach_s * e * dt_s
        for set_throttle in self._throttles:
            set_throttle(throttle)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class JsbsimPlant:
    """``n_runs`` JSBSim airframes with the linear ``Plant``'s interface (see sim_bridge/plant.py).

    A single run with float inputs returns floats; otherwise (n_runs,) arrays. Each run is
    its own JSBSim instance, so the plant's runs are independent: given the same servo
    outputs, a run's bits do not depend on ``n_runs`` (the sensors' noise, drawn for all runs
    at once, does, as for the linear plant).
    """

    def __init__(self, point: JsbsimPoint, dt_s: float, n_runs: int = 1) -> None:
        dt = require_in_range("dt_s", dt_s, 1e-4, 0.1, unit="s")
        if n_runs < 1 or n_runs != int(n_runs):
            raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs!r}")
        self.point, self.dt_s, self.n_runs = point, dt, int(n_runs)
        self.airframes = [Airframe(point, dt) for _ in range(self.n_runs)]
        self.trim = self.airframes[0].trim
        self.reset(0.0)

    @property
    def x(self) -> np.ndarray:
        """Deviation state about the trim, shape (n_runs, 5) (a copy: JSBSim holds the state)."""
        return np.array([a.state() for a in self.airframes])

    def columns(self) -> tuple:
        if self.n_runs == 1:
            return self.airframes[0].state()
        return tuple(self.x.T)

    @property
    def theta_rad(self) -> np.ndarray:
        return np.array([a.fdm["attitude/theta-rad"] for a in self.airframes])

    @property
    def q_rad_s(self) -> np.ndarray:
        return np.array([a.fdm["velocities/q-rad_sec"] for a in self.airframes])

    def reset(self, x0: float | np.ndarray = 0.0) -> None:
        x = np.broadcast_to(np.asarray(x0, dtype=np.float64), (self.n_runs, N_STATES))
        for a, row in zip(self.airframes, x, strict=True):
            a.set_state(row)

    def air_state(self):
        """(altitude [ft], true airspeed [ft/s]): floats for one run, else (n_runs,) arrays."""
        if self.n_runs == 1:
            return self.airframes[0].air_state()
        h, v = zip(*(a.air_state() for a in self.airframes), strict=True)
        return np.array(h), np.array(v)

    def run(self, v_rad, bias_rad_s2, gust_ft_s) -> list[tuple]:
        """Each servo sample of a frame in turn; (theta, q) after each (floats for one run)."""
        if (bias_rad_s2 != 0.0) if type(bias_rad_s2) is float else np.any(np.asarray(bias_rad_s2) != 0.0):
            raise ValueError("a pitching-moment bias has no input on the JSBSim plant")
        if self.n_runs == 1 and type(v_rad) is list and all(type(g) is float for g in gust_ft_s):
            return self.airframes[0].run(v_rad, gust_ft_s)  # a frame of one run on floats: no arrays
        # (samples, n_runs): a gust the same for every run (a float per sample) or one per run (turbulence)
        gusts = np.asarray([np.broadcast_to(np.asarray(g, dtype=np.float64), (self.n_runs,)) for g in gust_ft_s])
        if self.n_runs == 1:
            v = v_rad if isinstance(v_rad, list) else [float(np.asarray(s).reshape(-1)[0]) for s in v_rad]
            return self.airframes[0].run(v, gusts[:, 0].tolist())
        v = np.asarray(v_rad, dtype=np.float64)  # (samples, n_runs)
        per_run = [a.run(v[:, r].tolist(), gusts[:, r].tolist()) for r, a in enumerate(self.airframes)]
        return [(np.array([per_run[r][j][0] for r in range(self.n_runs)]),
                 np.array([per_run[r][j][1] for r in range(self.n_runs)])) for j in range(len(gusts))]

