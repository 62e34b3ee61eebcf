"""``pitchloop monitor``: the live dashboard of a vehicle on a link or tlog (``tools.monitor``):
its options, Ctrl-C and SIGTERM as a clean stop, and the drawing: redrawn in place with
``rich.live.Live`` on a terminal, printed once at the end elsewhere (``run_monitor``).
"""

from __future__ import annotations

import argparse
import signal
import time
from collections.abc import Callable

from rich.console import Console

import tools.cli.options as options
from tools.monitor import DEFAULT_LINK, MonitorSession, MonitorState


def run_monitor(url: str, sysid: int | None = None, refresh_hz: float = 4.0, duration_s: float | None = None,
                console: Console | None = None, speed: float = 1.0,
                stop: Callable[[], bool] | None = None, clock: Callable[[], float] = time.monotonic) -> MonitorState:
    """Watch ``url`` until ``duration_s`` passes, the log ends, ``stop()`` says so, or Ctrl-C;
    returns the final state. On a terminal the dashboard is redrawn ``refresh_hz`` times a second;
    otherwise (headless) it is printed once, at the end (``MonitorSession`` for ``clock``)."""
    console = console or Console()
    session = MonitorSession(url, sysid, refresh_hz, duration_s, speed, stop, clock)
    try:
        if console.is_terminal:
            from rich.live import Live

            with Live(session.screen(), console=console, auto_refresh=False, redirect_stdout=False,
                      redirect_stderr=False) as live:
                try:
                    while not session.done():
                        session.pump_period()
                        live.update(session.screen(), refresh=True)
                except KeyboardInterrupt:
                    pass
                live.update(session.screen(final=True), refresh=True)
        else:
            try:
                while not session.done():
                    session.pump_period()
            except KeyboardInterrupt:
                pass
            console.print(session.screen(final=True))
    finally:
        session.close()
    return session.state


def cmd_monitor(args: argparse.Namespace) -> int:
    if args.refresh <= 0:
        raise ValueError(f"--refresh must be > 0 Hz, got {args.refresh}")
    # Ctrl-C and SIGTERM set a flag the loop reads (a clean exit with the last screen left in
    # place) rather than raising KeyboardInterrupt, which third-party code with a bare ``except:``
    # (pymavlink has some) can swallow, leaving the monitor running.
    stopping: list[int] = []
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, lambda signum, _frame: stopping.append(signum))
    try:
        run_monitor(args.link, args.sysid, args.refresh, args.duration, speed=args.speed,
                    stop=lambda: bool(stopping))
    except KeyboardInterrupt:
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="live terminal dashboard of a vehicle on a MAVLink link or tlog")
    p.add_argument("link", nargs="?", default=DEFAULT_LINK, type=options.link_or_log,
                   help=f"pymavlink connection string, DEV,BAUD for a serial device, or a .tlog file "
                        f"(default {DEFAULT_LINK})")
    p.add_argument("--sysid", type=options.sysid, help="vehicle system id (default: the first vehicle HEARTBEAT)")
    p.add_argument("--refresh", type=options.positive_float, default=4.0, metavar="HZ",
                   help="screen refresh rate (default 4)")
    p.add_argument("--duration", type=options.positive_float, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--speed", type=options.positive_float, default=1.0, metavar="X",
                   help="tlog only: play X times faster than recorded (default 1)")
    p.set_defaults(func=cmd_monitor)
