"""The paper's gain-scheduling method carried to another airframe (``pitchloop design`` parses and
prints in ``tools/cli/design.py``): trim and linearise a grid (``design_grid``, ``trim_models``),
fit the schedule (``jsbsim_design``, ``delilah_design``), plot the fit (``plot_design``).
Details: docs/jsbsim.md, section "Module notes: tools/design.py".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autopilot.loop.scheduler import BASIS_TERMS, GainSchedule, basis_matrix, fitted_gains, model_gains
from sim_bridge.envelope import ENVELOPE_P_PSF, N_STATES, FlightPoint, grid_points
from sim_bridge.jsbsim_plant import Airframe, JsbsimError, JsbsimPoint

DESIGN_FORMAT = "pitchloop-design"
DELILAH = "delilah"
DEFAULT_ALTITUDES_FT = tuple(float(h) for h in range(0, 40001, 5000))
DEFAULT_MACHS = tuple(round(0.40 + 0.05 * i, 2) for i in range(11))  # 0.40 .. 0.90
STATE_STEPS = (1.0, 0.5, 10.0, 0.002, 0.002)
"""Central-difference half steps for x1..x5 [ft/s, ft/s, ft, rad, rad/s]: small against trim
(u ~ 600 ft/s, alpha ~ 0.05 rad) yet far above JSBSim's rounding."""
SERVO_STEP_RAD = 0.005
P_POLE_FRACTION = 0.4
MACH_POLE_MARGIN = 0.25


@dataclass(frozen=True)
class Model:
    """One linearisation, in the paper's form (a ``FlightPoint``), with the trim it was taken at."""

    point: FlightPoint
    theta0_rad: float
    """The trim's pitch attitude (JSBSim's own; for Delilah asin(g31), the digest's rule)."""
    alpha0_rad: float | None = None
    elevator_trim_norm: float | None = None
    throttle_norm: float | None = None

    @property
    def stable(self) -> bool:
        return bool(np.max(self.point.eigenvalues.real) < 0.0)

    def modes(self) -> dict:
        """Short period (the fastest oscillatory pair) and phugoid (the slowest): omega_n, zeta."""
        pairs = sorted((ev for ev in self.point.eigenvalues if ev.imag > 0.0), key=abs)
        out = {}
        picks = (("short_period", pairs[-1] if pairs else None), ("phugoid", pairs[0] if len(pairs) > 1 else None))
        for name, ev in picks:
            out[name] = None if ev is None else {"omega_rad_s": float(abs(ev)), "zeta": float(-ev.real / abs(ev))}
        return out


def central_differences(f: Callable[[np.ndarray, float], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """G = df/dx and H = df/dv at x = 0, v = 0 by central differences."""
    G = np.zeros((N_STATES, N_STATES))
    for j, step in enumerate(STATE_STEPS):
        e = np.zeros(N_STATES)
        e[j] = step
        G[:, j] = (f(e, 0.0) - f(-e, 0.0)) / (2.0 * step)
    zero = np.zeros(N_STATES)
    H = (f(zero, SERVO_STEP_RAD) - f(zero, -SERVO_STEP_RAD)) / (2.0 * SERVO_STEP_RAD)
    return G, H


def jsbsim_model(point: JsbsimPoint) -> Model:
    """Trim the aircraft at the point and linearise it (raises JsbsimError where it cannot trim)."""
    airframe = Airframe(point, 1.0 / 512.0)
    t = airframe.trim
    G, H = central_differences(airframe.derivatives)
    linear = FlightPoint(point.id, point.altitude_ft, point.mach, point.p_psf, G, H, reconstructed=False)
    return Model(linear, t.theta_rad, t.alpha_rad, t.elevator_trim_norm, t.throttle_norm)


def delilah_models() -> list[Model]:
    """The 42 Delilah grid models, put through the same finite differences."""
    out = []
    for pt in grid_points():
        G, H = central_differences(lambda x, v, pt=pt: pt.G @ x + pt.H * v)
        linear = FlightPoint(pt.id, pt.altitude_ft, pt.mach, pt.p_psf, G, H, reconstructed=pt.reconstructed)
        out.append(Model(linear, linear.theta_trim_rad))
    return out


def grid(altitudes_ft: Sequence[float], machs: Sequence[float], p_range_psf: tuple[float, float],
         aircraft: str) -> list[JsbsimPoint]:
    """The grid points whose ISA dynamic pressure lies in ``p_range_psf``, by altitude then Mach."""
    lo, hi = p_range_psf
    points = [JsbsimPoint(aircraft, float(h), float(m)) for h in altitudes_ft for m in machs]
    return [p for p in points if lo <= p.p_psf <= hi]


def fit_schedule(models: Sequence[Model], name: str, source: str,
                 p_min_psf: float) -> tuple[GainSchedule, np.ndarray]:
    """Least-squares fit of the (19)-(20) basis to the per-model K1, K2; returns (schedule, K per model).

    ``p_min_psf``: the grid's lower dynamic-pressure limit, which places the p pole.
    """
    if len(models) < len(BASIS_TERMS):
        raise ValueError(f"{len(models)} model(s): the fit of {len(BASIS_TERMS)} coefficients needs at least "
                         f"{len(BASIS_TERMS)}")
    K = np.array([model_gains(m.point.G, m.point.H) for m in models])
    p = np.array([m.point.p_psf for m in models])
    mach = np.array([m.point.mach for m in models])
    p_pole = P_POLE_FRACTION * p_min_psf
    mach_pole = mach.max() + MACH_POLE_MARGIN
    A = basis_matrix(p, mach, p_pole, mach_pole)
    k1 = np.linalg.lstsq(A, K[:, 0], rcond=None)[0]
    k2 = np.linalg.lstsq(A, K[:, 1], rcond=None)[0]
    schedule = GainSchedule(name, tuple(float(c) for c in k1), tuple(float(c) for c in k2), float(p_pole),
                            float(mach_pole), (float(p.min()), float(p.max())), (float(mach.min()), float(mach.max())),
                            source)
    return schedule, K


def fit_warnings(models: Sequence[Model]) -> list[str]:
    """What the fit's residuals cannot show: a fit of few models more than the basis has terms passes
    through them whatever lies between, and models on one altitude or one Mach leave most of the
    envelope's (p, M) rectangle, over which the schedule is declared, without a model."""
    out = []
    n, terms = len(models), len(BASIS_TERMS)
    if n < 2 * terms:
        out.append(f"{n} models for the {terms} coefficients of each gain: the fit's residual (at {n - terms} "
                   f"degrees of freedom) says little of the schedule between them; give at least {2 * terms}")
    for axis, values in (("altitude", {m.point.altitude_ft for m in models}), ("Mach", {m.point.mach for m in models})):
        if len(values) == 1:
            out.append(f"every model at one {axis}: the schedule is declared over a (p, M) rectangle that "
                       "has models only along one curve of it")
    return out


def design(models: Sequence[Model], name: str, source: str, p_min_psf: float) -> dict:
    """The design record: schedule, per-model gains, modes and residuals of the fit."""
    bad = [m.point.id for m in models if not m.point.H[4] > 0.0]
    if bad:
        raise ValueError(f"h5 <= 0 at {', '.join(bad)}: positive servo output must pitch the nose up")
    schedule, K = fit_schedule(models, name, source, p_min_psf)
    fit = schedule.gains(np.array([m.point.p_psf for m in models]), np.array([m.point.mach for m in models]))
    records = []
    for i, m in enumerate(models):
        pt = m.point
        records.append({
            "id": pt.id, "altitude_ft": pt.altitude_ft, "mach": pt.mach, "p_psf": pt.p_psf,
            "theta0_rad": m.theta0_rad, "alpha0_rad": m.alpha0_rad,
            "elevator_trim_norm": m.elevator_trim_norm, "throttle_norm": m.throttle_norm,
            "G": pt.G.tolist(), "H": pt.H.tolist(), "h5": float(pt.H[4]),
            "eigenvalues": [[float(ev.real), float(ev.imag)] for ev in pt.eigenvalues],
            "stable": m.stable, **m.modes(),
            "K1": float(K[i, 0]), "K2": float(K[i, 1]),
            "K1_fit": float(fit.K1[i]), "K2_fit": float(fit.K2[i]),
        })
    warnings = fit_warnings(models)
    rel1 = np.array([r["K1_fit"] / r["K1"] - 1.0 for r in records])
    rel2 = np.array([r["K2_fit"] / r["K2"] - 1.0 for r in records])
    return {"format": DESIGN_FORMAT, "aircraft": name, "schedule": schedule.to_json(), "points": records,
            "fit": {"K1_max_rel_residual": float(np.max(np.abs(rel1))),
                    "K1_rms_rel_residual": float(np.sqrt(np.mean(rel1 ** 2))),
                    "K2_max_rel_residual": float(np.max(np.abs(rel2))),
                    "K2_rms_rel_residual": float(np.sqrt(np.mean(rel2 ** 2)))},
            "unstable_models": [r["id"] for r in records if not r["stable"]], "warnings": warnings,
            "method": {"state_steps": list(STATE_STEPS), "servo_step_rad": SERVO_STEP_RAD,
                       "p_pole_fraction": P_POLE_FRACTION, "mach_pole_margin": MACH_POLE_MARGIN}}


PID_RATE_GAINS = ("PID_RATE_P", "PID_RATE_I", "PID_RATE_D", "PID_RATE_FF")
"""The PID's gains in rad of servo per unit of rate error: what the control power sets."""


def middle_point(p_psf: Sequence[float], mach: Sequence[float], p_range: tuple[float, float],
                 mach_range: tuple[float, float]) -> int:
    """The index of the point nearest the middle of an envelope in (p, M), each axis normalised by its span."""
    (p_lo, p_hi), (m_lo, m_hi) = p_range, mach_range
    return int(np.argmin(np.hypot((np.asarray(p_psf) - (p_lo + p_hi) / 2) / (p_hi - p_lo),
                                  (np.asarray(mach) - (m_lo + m_hi) / 2) / (m_hi - m_lo))))


def airframe_pid_params(record: dict) -> tuple[dict, str]:
    """The PID's airframe parameters for a design, as a schedule file's ``params``, and where they come from.

    Delilah's measured ranges and defaults, the rate gains' times h5(Delilah) / h5(airframe) at the
    two envelopes' middle points (so that they span the same loop bandwidths; TCONST, in s, is
    not scaled), and PID_REF_EAS the ISA equivalent airspeed at the airframe's middle point (the
    airspeed scaler is 1 there). A start for ``pitchloop tune --law pid --aircraft``, which tunes in
    these ranges; not measured on the airframe."""
    from autopilot.core import units
    from autopilot.core.air_data import dynamic_pressure_pa, equivalent_airspeed_m_s
    from autopilot.core.atmosphere import isa
    from autopilot.params import PARAM_BY_NAME
    from sim_bridge.envelope import ENVELOPE_MACH

    sched, pts = record["schedule"], record["points"]
    mid = pts[middle_point([r["p_psf"] for r in pts], [r["mach"] for r in pts], tuple(sched["p_range_psf"]),
                           tuple(sched["mach_range"]))]
    grid = grid_points()
    delilah = grid[middle_point([g.p_psf for g in grid], [g.mach for g in grid], ENVELOPE_P_PSF, ENVELOPE_MACH)]
    scale = float(f"{delilah.H[4] / mid['h5']:.3g}")

    def sig(x: float) -> float:
        return float(f"{x:.4g}")
    params = {n: {"default": sig(s.default * scale), "lo": sig(s.lo * scale), "hi": sig(s.hi * scale)}
              for n, s in ((n, PARAM_BY_NAME[n]) for n in PID_RATE_GAINS)}
    static_pa = isa(units.ft_to_m(mid["altitude_ft"])).pressure_pa
    eas = round(float(equivalent_airspeed_m_s(dynamic_pressure_pa(static_pa, mid["mach"]))), 1)
    ref = PARAM_BY_NAME["PID_REF_EAS"]
    params["PID_REF_EAS"] = {"default": min(max(eas, ref.lo), ref.hi), "lo": ref.lo, "hi": ref.hi}
    source = (f"pitchloop design --aircraft {record['aircraft']}: Delilah's PID ranges and defaults with the rate "
              f"gains' times {scale:g} (h5 at {delilah.id} / h5 at {mid['id']}), PID_REF_EAS the ISA EAS at "
              f"{mid['id']}; tune in them with pitchloop tune --law pid --aircraft {record['aircraft']}")
    return params, source


def delilah_check(record: dict) -> dict:
    """How the Delilah design compares with the paper: K1 against 44/h5 of each model, the fit against (19)-(20)."""
    by_id = {pt.id: pt for pt in grid_points()}
    pts = record["points"]
    k1_exact = np.array([44.0 / by_id[r["id"]].H[4] for r in pts])
    k1 = np.array([r["K1"] for r in pts])
    paper = fitted_gains(np.array([r["p_psf"] for r in pts]), np.array([r["mach"] for r in pts]))
    k1_fit = np.array([r["K1_fit"] for r in pts])
    k2_fit = np.array([r["K2_fit"] for r in pts])
    return {"K1_vs_44_over_h5_max_rel": float(np.max(np.abs(k1 / k1_exact - 1.0))),
            "K1_fit_vs_paper_19_max_rel": float(np.max(np.abs(k1_fit / paper.K1 - 1.0))),
            "K2_fit_vs_paper_20_max_rel": float(np.max(np.abs(k2_fit / paper.K2 - 1.0))),
            "paper_19_vs_44_over_h5_max_rel": float(np.max(np.abs(paper.K1 / k1_exact - 1.0)))}


def plot_design(record: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = record["points"]
    p = np.array([r["p_psf"] for r in pts])
    mach = np.array([r["mach"] for r in pts])
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    for row, name in enumerate(("K1", "K2")):
        k = np.array([r[name] for r in pts])
        kf = np.array([r[f"{name}_fit"] for r in pts])
        sc = ax[row, 0].scatter(p, k, c=mach, cmap="viridis", label=f"{name} per model")
        ax[row, 0].scatter(p, kf, marker="x", color="k", s=18, label="fit (19)-(20) basis")
        ax[row, 0].set_xlabel("dynamic pressure p [psf]")
        ax[row, 0].set_ylabel(name)
        ax[row, 0].legend(fontsize=8)
        fig.colorbar(sc, ax=ax[row, 0], label="Mach")
        ax[row, 1].scatter(p, 100.0 * (kf / k - 1.0), c=mach, cmap="viridis")
        ax[row, 1].axhline(0.0, color="k", lw=0.5)
        ax[row, 1].set_xlabel("dynamic pressure p [psf]")
        ax[row, 1].set_ylabel(f"{name} fit residual [%]")
    for a in ax.ravel():
        a.grid(True, alpha=0.3)
    fig.suptitle(f"pitchloop design: {record['aircraft']}, {len(pts)} models")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def design_grid(aircraft: str, altitudes_ft: Sequence[float] | None = None, machs: Sequence[float] | None = None,
                p_range_psf: Sequence[float] | None = None) -> list[JsbsimPoint]:
    """The JSBSim grid a design trims (None: the defaults, the paper's 200..900 psf); ValueError if no
    point of it lies in the dynamic-pressure range."""
    p_range = tuple(p_range_psf or ENVELOPE_P_PSF)
    points = grid(altitudes_ft or DEFAULT_ALTITUDES_FT, machs or DEFAULT_MACHS, p_range, aircraft)
    if not points:
        raise ValueError(f"no grid point has a dynamic pressure in [{p_range[0]:g}, {p_range[1]:g}] psf")
    return points


def trim_models(points: Sequence[JsbsimPoint], advance: Callable[[int], None] = lambda n: None,
                warn: Callable[[str], None] = lambda text: None) -> tuple[list[Model], list[str]]:
    """Each point trimmed and linearised (``advance(1)`` after each); a grid corner the aircraft cannot
    fly level is said to ``warn`` and left out. Returns the models and the ids left out."""
    models, untrimmed = [], []
    for pt in points:
        try:
            models.append(jsbsim_model(pt))
        except JsbsimError as exc:
            untrimmed.append(pt.id)
            warn(f"{exc}: left out")
        advance(1)
    return models, untrimmed


def jsbsim_design(models: Sequence[Model], untrimmed: list[str], aircraft: str, p_min_psf: float) -> dict:
    """The design record of a JSBSim aircraft's models, with the points left out and the PID's
    airframe parameters (``airframe_pid_params``)."""
    source = (f"pitchloop design --aircraft {aircraft}: JSBSim trim and central-difference linearisation at "
              f"{len(models)} points")
    record = design(models, aircraft, source, p_min_psf)
    record["untrimmed"] = untrimmed
    record["params"], record["params_source"] = airframe_pid_params(record)
    return record


def delilah_design() -> dict:
    """The same pipeline on the 42 linear Delilah models, with its check against the paper."""
    source = "pitchloop design --aircraft delilah: the 42 reconstructed Delilah models"
    record = design(delilah_models(), DELILAH, source, ENVELOPE_P_PSF[0])
    record["check"] = delilah_check(record)
    return record
