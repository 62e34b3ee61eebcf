"""Benchmark of tlog replay: refly throughput and memory on a one-hour 64 Hz flight.

The long tlog is made the way the two processes make one, only faster than real time: a 10 s
flight at point a is flown in process (SimWorld + PitchLoop), its 641 sensor frames are
cycled for an hour (230,400 frames, frame k stamped time_boot_ms = floor(k * 1000 / 64)),
and every frame is written with the project's own senders (``true_state_messages``,
``sensor_frame_messages`` as system 2, ``actuator_frame_messages`` as system 1 with a PitchLoop's
answer, HEARTBEAT at 1 Hz) through real pymavlink encoding into a ``TlogWriter``, stamped at
real-time Unix times. So refly must match it bit for bit, which the benchmark checks.

Each measurement runs in a fresh child process, so its peak RSS (``ru_maxrss``) is its own;
the import-only child gives the baseline. ``tracemalloc`` (a separate child: it slows Python
down) gives the peak of Python allocations during refly.

    python bench/bench_replay.py [--hours 1 | --minutes 5] [--tlog FILE] [--regenerate] [--json FILE]

``generate`` (and ``ensure_tlog``) also makes the logs of ``bench/bench_report.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_TLOG = Path("/tmp/pitchloop-bench/refly-1h.tlog")
SHORT_TLOG = Path("/tmp/pitchloop-bench/refly-5min.tlog")
"""The same flight for 5 minutes (``--minutes 5``): what a long log's figures are compared with."""
KINDS = ("scan", "reader-refly-types", "reader-all", "pymavlink-parse", "pymavlink-decode", "mavlogfile",
         "mavlink_connection")
REFERENCE_RECORDS = 200_000
"""pymavlink's own readers are timed on the file's first records (mavlogfile would take minutes)."""


class _TlogSender:
    """Stands in for a Link: packs each message with real pymavlink and records it, stamped."""

    def __init__(self, writer, source_system: int, source_component: int = 1) -> None:
        from autopilot.wire.link import MAVLINK

        self.mav = MAVLINK.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.writer = writer
        self.unix_time_s = 0.0

    def send(self, msg) -> None:
        self.writer.write(msg.pack(self.mav), self.unix_time_s)

    def send_many(self, msgs) -> None:
        for msg in msgs:
            self.send(msg)


def generate(path: Path, hours: float) -> dict:
    """Write the long pitchloop tlog at ``path``; return what was written."""
    import numpy as np

    from autopilot.core.scenario import PAPER
    from autopilot.core.timing import frame_time_ms, frame_time_us
    from autopilot.loop.command_profiles import make_profile
    from autopilot.loop.pitch_loop import PitchLoop
    from autopilot.wire.frames import SensorFrame
    from autopilot.wire.link import MAVLINK
    from autopilot.wire.sim_link import actuator_frame_messages, sensor_frame_messages, true_state_messages
    from autopilot.wire.tlog import TlogWriter
    from sim_bridge.envelope import get_point
    from sim_bridge.world import SimWorld

    t0 = time.perf_counter()
    # 1. A real 10 s flight, in process: the sensor frames and true state of each frame.
    world = SimWorld(get_point("a"), 1, "paper-mc", 0, x0=PAPER.initial_state()[None, :])
    fly = PitchLoop(profile=make_profile(PAPER.profile))
    source = []
    for k in range(PAPER.n_frames + 1):
        frame = world.sensor_frame()
        f = [float(np.float32(np.ravel(v)[0])) for v in (frame.pitch_rad, frame.pitchspeed_rad_s, frame.press_abs_hpa,
                                                         frame.press_diff_hpa, frame.airspeed_m_s, frame.alt_m,
                                                         frame.climb_m_s)]
        temp = int(np.ravel(frame.temperature_cdegc)[0])
        truth = (float(world.plant.theta_rad[0]), float(world.plant.q_rad_s[0]), float(np.ravel(world.servo.v_rad)[0]))
        source.append((f, temp, truth))
        command = fly.step(frame, PAPER.engaged(frame.time_s))
        if k < PAPER.n_frames:
            from autopilot.wire.frames import ActuatorCommand

            world.advance(ActuatorCommand.from_controls(*command.to_controls()))
    # 2. Cycle it for the requested length and record both directions as the processes do.
    n_frames = round(hours * 3600 * 64)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = TlogWriter(path)
    sim, ap = _TlogSender(writer, 2), _TlogSender(writer, 1)
    loop = PitchLoop(profile=make_profile(PAPER.profile))
    unix0_s = 1_800_000_000.0
    base_flags = MAVLINK.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAVLINK.MAV_MODE_FLAG_HIL_ENABLED
    for k in range(n_frames):
        (pitch, q, p_abs, p_diff, tas, alt, climb), temp, (theta, q_true, v) = source[k % len(source)]
        ms = frame_time_ms(k)
        sim.unix_time_s = ap.unix_time_s = unix0_s + k / 64.0
        if k % 64 == 0:
            ap.send(MAVLINK.MAVLink_heartbeat_message(MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_GENERIC,
                                                      base_flags, 0, MAVLINK.MAV_STATE_ACTIVE, 3))
        sim.send_many(true_state_messages(frame_time_us(k), theta, q_true, v, alt))
        frame = SensorFrame(ms, pitch, q, p_abs, p_diff, temp, tas, alt, climb)
        sim.send_many(sensor_frame_messages(frame))
        engaged = PAPER.engaged(frame.time_s)
        command = loop.step(frame, engaged)
        s = loop.status
        ap.unix_time_s += 0.0002
        ap.send_many(actuator_frame_messages(
            ms, command, base_flags | (MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED if engaged else 0),
            float(s.theta_c_rad), float(s.dtheta_c_rad_s)))
    writer.close()
    return {"path": str(path), "frames": n_frames, "bytes": path.stat().st_size,
            "generate_s": time.perf_counter() - t0}


def ensure_tlog(path: Path, hours: float, regenerate: bool = False) -> dict | None:
    """Generate the ``hours``-long log at ``path`` unless a file is there already (``regenerate``:
    anyway); returns what ``generate`` wrote, None if the file was kept."""
    if not regenerate and path.is_file() and path.stat().st_size > 0:
        return None
    return generate(path, hours)


# --- children: one measurement each, in a fresh process ----------------------------------------
def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _pymavlink_alone(kind: str, path: str, out: dict) -> float:
    """pymavlink alone on the file's first packets (held in memory, untimed, no tlog container):
    its parser fed each packet as it asks (bytes_needed, parse_char), which is what the reader
    does per record, or MAVLink.decode on the packet already cut out. Returns the timed start."""
    from autopilot.wire.link import MAVLINK
    from tools import tlog

    buffers = []
    for _, msg in tlog.TlogReader(path):
        buffers.append(bytes(msg.get_msgbuf()))
        if len(buffers) >= REFERENCE_RECORDS:
            break
    mav = MAVLINK.MAVLink(None)
    mav.robust_parsing = True
    t0 = time.perf_counter()
    if kind == "pymavlink-decode":
        for b in buffers:
            mav.decode(bytearray(b))
    else:
        needed, parse = mav.bytes_needed, mav.parse_char
        for b in buffers:
            p = 0
            while parse(b[p:p + (k := needed())]) is None:
                p += k
    out.update(records=len(buffers))
    return t0


def _mavutil_reader(kind: str, path: str, out: dict, t0: float) -> None:
    """pymavlink's own tlog readers on the file's first REFERENCE_RECORDS records."""
    from pymavlink import mavutil

    log = mavutil.mavlogfile(path) if kind == "mavlogfile" else mavutil.mavlink_connection(path)
    if kind == "mavlink_connection":
        out["open_s"] = time.perf_counter() - t0
    n = 0
    while n < REFERENCE_RECORDS and log.recv_msg() is not None:
        n += 1
    out.update(records=n, reader=type(log).__name__)


def child(kind: str, path: str) -> dict:
    import tracemalloc

    from tools import replay  # these load pymavlink's mavutil and the dialect too
    from tools.logs import reader as tlog

    out: dict = {"kind": kind, "rss_before_mib": _rss_mib()}
    t0 = time.perf_counter()
    if kind == "baseline":
        pass
    elif kind == "refly":
        r = replay.refly(path)
        out.update(records=r.records, frames=r.frames, compared=r.compared, mismatches=r.mismatches,
                   decoded=r.summary.decoded)
    elif kind == "refly-tracemalloc":
        tracemalloc.start()
        r = replay.refly(path)
        out["tracemalloc_peak_mib"] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        out.update(records=r.records)
    elif kind == "scan":
        s = tlog.scan(path)
        out.update(records=s.records)
    elif kind == "reader-refly-types":
        reader = tlog.TlogReader(path, types=replay.PITCHLOOP_TYPES, sysids=(1, 2))
        n = sum(1 for _ in reader)
        out.update(records=reader.summary.records, decoded=n)
    elif kind == "reader-all":
        reader = tlog.TlogReader(path)
        n = sum(1 for _ in reader)
        out.update(records=reader.summary.records, decoded=n)
    elif kind in ("pymavlink-parse", "pymavlink-decode"):
        t0 = _pymavlink_alone(kind, path, out)
    elif kind in ("mavlogfile", "mavlink_connection"):
        _mavutil_reader(kind, path, out, t0)
    else:
        raise SystemExit(f"unknown child {kind!r}")
    out["wall_s"] = time.perf_counter() - t0
    out["rss_peak_mib"] = _rss_mib()
    if out.get("records"):
        out["records_per_s"] = out["records"] / out["wall_s"]
    return out


def run_child(kind: str, path: Path) -> dict:
    res = subprocess.run([sys.executable, __file__, "--child", kind, "--tlog", str(path)], capture_output=True,
                         text=True, check=True, cwd=ROOT)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--minutes", type=float, help="the log's length in minutes instead of --hours")
    ap.add_argument("--tlog", type=Path, default=DEFAULT_TLOG)
    ap.add_argument("--regenerate", action="store_true")
    ap.add_argument("--repeat", type=int, default=3, help="refly runs (best and median reported)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, str(args.tlog))))
        return 0
    if args.minutes is not None:
        args.hours = args.minutes / 60.0
    frames = round(args.hours * 3600 * 64)
    info = None
    if args.regenerate or not args.tlog.is_file():
        info = generate(args.tlog, args.hours)
        print(f"generated {info['frames']} frames, {info['bytes'] / 2**20:.1f} MiB in {info['generate_s']:.1f} s: "
              f"{args.tlog}")
    report: dict = {
        "machine": {"python": platform.python_version(), "nproc": os.cpu_count(), "load": os.getloadavg()},
        "tlog": {"path": str(args.tlog), "bytes": args.tlog.stat().st_size, "frames_expected": frames},
        "generate": info,
    }
    runs = [run_child("refly", args.tlog) for _ in range(max(1, args.repeat))]
    runs.sort(key=lambda r: r["wall_s"])
    report["refly"] = runs
    report["baseline"] = run_child("baseline", args.tlog)
    report["refly_tracemalloc"] = run_child("refly-tracemalloc", args.tlog)
    for kind in KINDS:
        report[kind] = run_child(kind, args.tlog)
    best, median = runs[0], runs[len(runs) // 2]
    print(f"tlog: {report['tlog']['bytes'] / 2**20:.1f} MiB, {best['records']} records, {best['frames']} frames")
    print(f"refly: best {best['wall_s']:.1f} s = {best['records_per_s']:,.0f} records/s "
          f"(median {median['records_per_s']:,.0f}/s), compared {best['compared']}, mismatches {best['mismatches']}")
    base_mib = report["baseline"]["rss_peak_mib"]
    print(f"refly peak RSS {best['rss_peak_mib']:.0f} MiB (imports alone {base_mib:.0f} MiB), "
          f"tracemalloc peak {report['refly_tracemalloc']['tracemalloc_peak_mib']:.2f} MiB")
    for kind in KINDS:
        r = report[kind]
        extra = f", open {r['open_s']:.1f} s" if "open_s" in r else ""
        print(f"{kind}: {r['records_per_s']:,.0f} records/s over {r['records']} records, "
              f"peak RSS {r['rss_peak_mib']:.0f} MiB{extra}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0 if best["mismatches"] == 0 and best["frames"] == frames else 1


if __name__ == "__main__":
    sys.exit(main())
