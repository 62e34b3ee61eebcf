"""Flight-review figures of a recorded flight: ``report``'s and ``replay refly``'s plots.

Both draw the flight over time with its mode segments as shaded bands (engaged segments
tinted, each labelled with its mode on the top panel), so a reader sees at once where the
loop flew, where it stood by, and how each quantity behaved there.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tools.logs.signals import Segment  # noqa: E402

ENGAGED_COLOUR = "#cfe8cf"
STANDBY_COLOUR = "#eeeeee"
LABEL_MIN_WIDTH = 0.02
"""The narrowest mode band labelled, as a fraction of the flight."""
TITLE_SEGMENTS = 6
"""Engaged segments named in the report plot's title (the table has them all)."""
DPI = 80
REVIEW_WIDTH_IN = 10.0
PIXEL_COLUMNS = int(REVIEW_WIDTH_IN * DPI)
"""A decimated timeline is drawn at one column per pixel of the figure's width."""


def shade_segments(axes: Sequence, segments: Sequence[Segment]) -> None:
    """Mode bands on every axis; the mode names on the first, over the bands wide enough for one
    (``LABEL_MIN_WIDTH`` of the flight: a mode flapping at each heartbeat would write them over each other)."""
    span_s = segments[-1].end_s - segments[0].start_s if segments else 0.0
    for seg in segments:
        colour = ENGAGED_COLOUR if seg.engaged else STANDBY_COLOUR
        for a in axes:
            a.axvspan(seg.start_s, seg.end_s, color=colour, alpha=0.6, lw=0, zorder=0)
        if seg.duration_s < LABEL_MIN_WIDTH * span_s:
            continue
        top = axes[0]
        top.text(0.5 * (seg.start_s + seg.end_s), 1.01, seg.mode, transform=top.get_xaxis_transform(),
                 ha="center", va="bottom", fontsize=7, clip_on=False)


def _finish(fig, axes, title: str, path: str | Path) -> Path:
    for a in axes:
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out


def _trace(a, tl, name: str, scale=None, step: bool = False, **style) -> None:
    """One series of a report's timeline (``tools.plot_timeline``): its samples while the timeline
    holds them all, else each pixel column's minimum and maximum joined by one line: the trace at
    the plot's resolution, every peak in it."""
    scale = scale or (lambda x: x)
    if tl.exact:
        t, y = tl.time_s, scale(tl.values(name))
        if step:
            a.step(t, y, where="post", **style)
        else:
            a.plot(t, y, **style)
        return
    cols = tl.pixel_columns(PIXEL_COLUMNS)
    t = np.repeat(cols.time_s, 2)
    y = np.column_stack((scale(cols.lo(name)), scale(cols.hi(name)))).ravel()
    a.plot(t, y, **style)


def plot_review(rep, path: str | Path) -> Path:
    """``report``: pitch and command, rate, stabiliser command and servo, sigma, K1/K2 (clamped
    time hatched), over the flight, with the mode bands."""
    tl, d = rep.timeline, np.degrees
    fig, ax = plt.subplots(5, 1, figsize=(REVIEW_WIDTH_IN, 12), sharex=True)
    shade_segments(ax, [s.segment for s in rep.segments])
    _trace(ax[0], tl, "theta_rad", d, lw=1.0, label="theta")
    _trace(ax[0], tl, "theta_c_rad", d, ls="--", lw=1.0, label="theta_c")
    ax[0].set_ylabel("pitch [deg]")
    _trace(ax[1], tl, "q_rad_s", d, lw=0.8, label="q")
    _trace(ax[1], tl, "dtheta_c_rad_s", d, ls="--", lw=0.8, label="dtheta_c/dt")
    ax[1].set_ylabel("pitch rate [deg/s]")
    _trace(ax[2], tl, "u_rad", d, lw=0.8, label="command u")
    _trace(ax[2], tl, "v_rad", d, step=True, lw=0.7, label="servo v")
    ax[2].set_ylabel("stabiliser [deg]")
    _trace(ax[3], tl, "sigma", color="C2", lw=0.8, label="sigma")
    ax[3].set_ylabel("sigma [rad/s]")
    _trace(ax[4], tl, "K1", lw=1.0, label="K1")
    _trace(ax[4], tl, "K2", lw=1.0, label="K2")
    ax[4].set_ylabel("gains")
    cols = tl if tl.exact else tl.pixel_columns(PIXEL_COLUMNS)
    clamped = cols.any("clamped")
    if clamped.any():
        ax[4].fill_between(cols.time_s, 0, 1, where=clamped, transform=ax[4].get_xaxis_transform(),
                           facecolor="none", hatch="///", edgecolor="C3", lw=0, label="schedule clamped")
    return _finish(fig, ax, review_title(rep), path)


def review_title(rep) -> str:
    """The report plot's title: the engaged segments' RMS e, the first ``TITLE_SEGMENTS`` of them."""
    parts = []
    for s in rep.engaged[:TITLE_SEGMENTS]:
        m = s.metrics_dict()
        parts.append(f"#{s.segment.index}: " + ("n/a" if m is None else
                     f"RMS e {'n/a' if m['rms_error_deg'] is None else format(m['rms_error_deg'], '.3g')} deg"
                     + (", LOST CONTROL" if m["diverged"] else "")))
    if len(rep.engaged) > TITLE_SEGMENTS:
        parts.append(f"{len(rep.engaged) - TITLE_SEGMENTS} more in the report")
    return f"report {Path(rep.path).name}: {len(rep.engaged)} engaged segments" + \
        (" (" + "; ".join(parts) + ")" if parts else "")


def plot_refly_review(result, path: str | Path) -> Path:
    """``replay refly``: recorded and re-flown command, their difference, pitch and the re-flown
    theta_c, with the mode bands of the segments refly compared over."""
    tr = result.traces
    if tr is None or not tr.time_s:
        raise ValueError("nothing to plot: no frames were re-flown")
    t = np.asarray(tr.time_s)
    rec, new = np.degrees(np.asarray(tr.recorded_u_rad)), np.degrees(np.asarray(tr.reflown_u_rad))
    fig, ax = plt.subplots(3, 1, figsize=(REVIEW_WIDTH_IN, 8), sharex=True)
    shade_segments(ax, [s.segment for s in result.segments])
    ax[0].plot(t, rec, label="recorded command", lw=1.4)
    ax[0].plot(t, new, "--", label="re-flown command", lw=0.9)
    ax[0].set_ylabel("stabiliser u [deg]")
    ax[1].plot(t, new - rec, color="C3", lw=0.8)
    ax[1].set_ylabel("re-flown - recorded [deg]")
    ax[2].plot(t, np.degrees(np.asarray(tr.theta_rad)), label="pitch (measured)")
    ax[2].plot(t, np.degrees(np.asarray(tr.theta_c_rad)), "--", label="theta_c (re-flown)")
    ax[2].set_ylabel("pitch [deg]")
    if result.kind == "pitchloop":
        verdict = f"{result.mismatches} mismatches in {result.compared} frames"
    else:
        verdict = "nothing compared" if result.diff_rms_deg is None else f"RMS diff {result.diff_rms_deg:.4g} deg"
    return _finish(fig, ax, f"refly {Path(result.path).name} ({result.kind}): {verdict}", path)
