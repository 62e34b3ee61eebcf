"""The demo's flight (``run_demo``): ``pitchloop sim`` and ``pitchloop autopilot`` as two OS processes
over loopback UDP MAVLink fly the paper scenario, the README's main job; it reads the bridge's
true-state log into tracking metrics, keeps both tlogs, and ends cleanly with both in STANDBY.
Details: docs/user_guide.md, section "Module notes: tools/demo.py".
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from autopilot.vehicle.param_file import write_param_file
from sim_bridge.bridge import read_true_log
from sim_bridge.servo import SERVO_RATE_HZ
from sim_bridge.world import make_plant
from tools.flight_setup import FlightSetup
from tools.metrics import compute_metrics
from tools.mode_script import ModeStep, ScriptedPilot

EXIT_IDLE_S = 2.0
"""The autopilot exits when the sim link has been quiet this long after the last frame: long
enough for a 1 Hz heartbeat of the STANDBY it went to when the simulation ended."""
GCS_TLOG = "autopilot-gcs0.tlog"
"""The autopilot's first ground-station link's tlog: what a ground station sees of the flight."""


class DemoError(RuntimeError):
    """A child process died or the flight did not finish: said plainly, never a traceback."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def true_log_metrics(log: dict[str, np.ndarray], engage_s: float):
    """The tracking metrics (``tools/metrics.py``) of a bridge log; theta_c is what the autopilot commanded
    for each frame."""
    theta_c = np.where(np.isfinite(log["theta_c_rad"]), log["theta_c_rad"], log["theta_rad"])
    dtheta_c = np.where(np.isfinite(log["dtheta_c_rad_s"]), log["dtheta_c_rad_s"], 0.0)
    return compute_metrics(log["time_s"], log["theta_rad"], theta_c, log["q_rad_s"], dtheta_c, log["v_rad"], engage_s)


def stop_child(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGINT (a clean stop), then SIGKILL if it has not exited within ``timeout_s``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def gcs_sysid_argv(ids: list[int] | None) -> list[str]:
    """The ``pitchloop autopilot`` arguments that give it these ``--gcs-sysid`` ids (none: its default)."""
    return [arg for i in ids or () for arg in ("--gcs-sysid", str(i))]


def gcs_urls(gcs: list[str] | None) -> list[str]:
    """The autopilot's ground-station links: those asked for, else one ``udpin`` on loopback that
    nobody has to listen on, so that ``GCS_TLOG`` records what a ground station would have seen."""
    return list(gcs) if gcs else [f"udpin:127.0.0.1:{free_udp_port()}"]


def _last_line(path: Path) -> str:
    lines = path.read_text().strip().splitlines() if path.exists() else []
    return lines[-1].strip() if lines else ""


def run_demo(out: Path, setup: FlightSetup, *, speed: float | None = None, realtime: bool = False,
             drop: float = 0.0, gcs: list[str] | None = None, serial: tuple[str, str] | None = None,
             timeout_s: float = 600.0, mode_steps: list[ModeStep] | None = None,
             gcs_sysids: list[int] | None = None) -> dict:
    """Fly ``setup`` over loopback UDP (or a serial pair) as two processes; return the summary record.

    The simulator flies ``setup.sim_argv()``, the autopilot ``setup.autopilot_argv()`` with the
    parameter table written to ``out/params.parm`` as its store (the ground station's changes land
    there, never in the file the table came from): in lockstep the true-state log is
    ``setup.fly()``'s, bit for bit. ``mode_steps``: modes a scripted ground station asks for
    during the flight (``tools.mode_script``); ``gcs_sysids``: the autopilot's ``--gcs-sysid`` ids
    (None: its default). The record's ``files`` are the names of the files the flight wrote in
    ``out``: the children's logs and tlogs, the true-state log and the store.
    """
    if drop and not realtime:
        raise ValueError(f"--drop {drop:g} needs --realtime: the lockstep loses no frames")
    if speed is not None and realtime:
        raise ValueError(f"--speed {speed:g} paces the lockstep and would be ignored with --realtime (1x real time)")
    duration_s = setup.scenario.duration_s
    late = [step for step in mode_steps or () if step.at_s >= duration_s]
    if late:
        raise ValueError(f"--mode-at {late[0].at_s:g}={late[0].mode.name} is not in the flight: it ends at "
                         f"--duration {duration_s:g} s")
    p = setup.point
    make_plant(p, 1.0 / SERVO_RATE_HZ, 1)  # a JSBSim condition that does not trim: refused before any child starts
    out.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    sim_url, ap_url = (f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}") if serial is None else serial
    exe = [sys.executable, "-m", "tools.cli"]
    sim_cmd = [*exe, "sim", "--listen", sim_url, *setup.sim_argv(), "--true-log", str(out / "true_state.csv"),
               "--tlog", str(out / "sim.tlog"), "--truth"]
    if realtime:
        sim_cmd += ["--realtime", "--drop", repr(drop)]
    elif speed:
        sim_cmd += ["--speed", repr(speed)]
    write_param_file(out / "params.parm", setup.params)
    ap_cmd = [*exe, "autopilot", "--sim", ap_url, *setup.autopilot_argv(), "--params", str(out / "params.parm"),
              "--tlog-dir", str(out), "--exit-idle", repr(EXIT_IDLE_S), *gcs_sysid_argv(gcs_sysids)]
    gcs_links = gcs_urls(gcs)
    pilot_port = free_udp_port()
    if mode_steps:
        gcs_links.append(f"udpout:127.0.0.1:{pilot_port}")
    for url in gcs_links:
        ap_cmd += ["--gcs", url]
    with ScriptedPilot(f"udpin:127.0.0.1:{pilot_port}", mode_steps) if mode_steps else contextlib.nullcontext():
        _fly_children(out, sim_cmd, ap_cmd, timeout_s)
    log = read_true_log(out / "true_state.csv")
    metrics = true_log_metrics(log, setup.scenario.engage_s)
    summary = metrics.summary()
    diverged = summary.pop("diverged_runs")
    events = [line.removeprefix("autopilot: ").strip() for line in (out / "autopilot.log").read_text().splitlines()
              if line.startswith("autopilot: mode ")]
    return {"id": p.id, "p_psf": p.p_psf, "mach": p.mach, "altitude_ft": p.altitude_ft, "runs": 1,
            "metrics": summary, "diverged_runs": diverged, "frames": int(log["frame"].size),
            "autopilot_modes": events,
            "stale_commands": int(np.count_nonzero(log["command_frame"] != log["frame"] * 1000 // 64)),
            "files": sorted(["sim.log", "autopilot.log", "true_state.csv", "sim.tlog", "autopilot-sim.tlog",
                             "params.parm", *(f"autopilot-gcs{i}.tlog" for i in range(len(gcs_links)))])}


@contextlib.contextmanager
def _terminated_exits():
    """While flying: SIGTERM raises SystemExit(143), so the ``finally`` that stops the children runs
    (the default action would end the demo and leave them running). Only the main thread may set it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _fly_children(out: Path, sim_cmd: list[str], ap_cmd: list[str], timeout_s: float) -> None:
    """Run the sim and the autopilot until the sim ends; DemoError if either fails. A SIGTERM to the
    demo (``kill``) stops both children too, as Ctrl-C does, then ends the demo with 143."""
    with open(out / "sim.log", "w") as sim_err, open(out / "autopilot.log", "w") as ap_err, _terminated_exits():
        sim = subprocess.Popen(sim_cmd, stderr=sim_err)
        ap = subprocess.Popen(ap_cmd, stderr=ap_err)
        try:
            deadline = time.monotonic() + timeout_s
            while sim.poll() is None:
                if ap.poll() is not None:
                    raise DemoError(f"autopilot exited early with code {ap.returncode} "
                                    f"({_last_line(out / 'autopilot.log')}); see {out / 'autopilot.log'}")
                if time.monotonic() > deadline:
                    raise DemoError(f"demo did not finish within {timeout_s:g} s")
                time.sleep(0.05)
            if sim.returncode != 0:
                raise DemoError(f"sim exited with code {sim.returncode} ({_last_line(out / 'sim.log')}); "
                                f"see {out / 'sim.log'}")
            # The autopilot stands by when the simulation ends and exits once the link is quiet.
            with contextlib.suppress(subprocess.TimeoutExpired):
                ap.wait(EXIT_IDLE_S + 5.0)
        finally:
            stop_child(sim)
            stop_child(ap)


def plot_true_log(log: dict[str, np.ndarray], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, d = log["time_s"], np.degrees
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(t, d(log["theta_rad"]), label="theta (true)")
    ax[0].plot(t, d(log["theta_c_rad"]), "--", label="theta_c (autopilot)")
    ax[0].set_ylabel("pitch [deg]")
    ax[1].plot(t, d(log["q_rad_s"]), label="q (true)")
    ax[1].plot(t, d(log["dtheta_c_rad_s"]), "--", label="dtheta_c/dt")
    ax[1].set_ylabel("pitch rate [deg/s]")
    ax[2].plot(t, d(log["u_rad"]), label="u command (over the wire)")
    ax[2].step(t, d(log["v_rad"]), where="post", label="servo v")
    ax[2].set_ylabel("stabiliser [deg]")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
