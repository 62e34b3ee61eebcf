"""Figures: the paper's Fig. 3 (nominal run), Figs. 4-5 (Monte Carlo bands), the envelope map."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tools.closed_loop import RunResult  # noqa: E402


def plot_run(result: RunResult, path: str | Path, title: str = "") -> Path:
    """Nominal run (run 0): theta and theta_c, q and dtheta_c, u and servo v; with more runs,
    the Monte Carlo mean and mean +/- 2 sigma of theta and q beside it."""
    t = result.time_s
    mc = result.theta_rad.shape[0] > 1
    fig, axes = plt.subplots(3, 2 if mc else 1, figsize=(12 if mc else 7, 8), sharex=True,
                             squeeze=False)
    d = np.degrees
    ax = axes[:, 0]
    ax[0].plot(t, d(result.theta_rad[0]), label="theta (true)")
    ax[0].plot(t, d(result.theta_c_rad[0]), "--", label="theta_c")
    ax[0].set_ylabel("pitch [deg]")
    ax[1].plot(t, d(result.q_rad_s[0]), label="q (true)")
    ax[1].plot(t, d(result.dtheta_c_rad_s[0]), "--", label="dtheta_c/dt")
    if not np.array_equal(result.q_used_rad_s, result.q_rad_s):  # measured q is the truth plus noise
        ax[1].plot(t, d(result.q_used_rad_s[0]), ":", label="q as the law saw it")
    if not np.array_equal(result.dtheta_c_used_rad_s, result.dtheta_c_rad_s):
        ax[1].plot(t, d(result.dtheta_c_used_rad_s[0]), "-.", label="dtheta_c/dt estimate")
    ax[1].set_ylabel("pitch rate [deg/s]")
    ax[2].plot(t, d(result.u_rad[0]), label="u command")
    ax[2].step(t, d(result.v_rad[0]), where="post", label="servo v")
    ax[2].set_ylabel("stabiliser [deg]")
    ax[2].set_xlabel("time [s]")
    ax[0].set_title("nominal run (Fig. 3)")
    if mc:
        for row, (name, trace, ref) in enumerate((("theta", result.theta_rad, result.theta_c_rad),
                                                  ("q", result.q_rad_s, result.dtheta_c_rad_s))):
            mean, sd = d(trace.mean(axis=0)), d(trace.std(axis=0))
            a = axes[row, 1]
            a.fill_between(t, mean - 2 * sd, mean + 2 * sd, alpha=0.3, label="mean +/- 2 sigma")
            a.plot(t, mean, label=f"{name} mean")
            a.plot(t, d(ref.mean(axis=0)), "--", label="command mean")
            a.set_title(f"{trace.shape[0]} Monte Carlo runs: {name} (Fig. {4 + row})")
        e = d(result.theta_rad - result.theta_c_rad)
        a = axes[2, 1]
        a.fill_between(t, e.mean(0) - 2 * e.std(0), e.mean(0) + 2 * e.std(0), alpha=0.3,
                       label="mean +/- 2 sigma")
        a.plot(t, e.mean(0), label="theta - theta_c mean")  # the y axis scales to the whole error, never clipped
        a.set_ylabel("tracking error [deg]")
        a.set_xlabel("time [s]")
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8, loc="best")
    fig.suptitle(title or f"point {result.point.id}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_envelope(points: list[dict], path: str | Path, title: str = "") -> Path:
    """Map of the mean RMS tracking error over (Mach, altitude), one marker per envelope point."""
    fig, ax = plt.subplots(figsize=(8, 5))
    mach = [p["mach"] for p in points]
    alt = [p["altitude_ft"] for p in points]
    rms = [p["metrics"]["rms_error_deg"]["mean"] for p in points]
    sc = ax.scatter(mach, alt, c=rms, s=260, cmap="viridis", edgecolors="k")
    for m, h, r in zip(mach, alt, rms, strict=True):
        ax.annotate(f"{r:.3f}", (m, h), textcoords="offset points", xytext=(0, 12), ha="center",
                    fontsize=7)
    fig.colorbar(sc, label="mean RMS theta error, t in [5, 10] s [deg]")
    ax.set_xlabel("Mach")
    ax.set_ylabel("altitude [ft]")
    ax.set_title(title or "envelope")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
