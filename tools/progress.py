"""Progress for long jobs: a rich bar on a terminal, one final line otherwise (logs, CI, pipes)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


class _Console(Console):
    def on_broken_pipe(self) -> None:
        """A closed stdout is the command line's to end quietly (``tools.cli.main``), not rich's exit 1."""
        raise BrokenPipeError


def console() -> Console:
    """The console every command prints its tables to (stdout, as print() would).

    Off a terminal (a pipe, a log file) rich would assume 80 columns and cut wide tables'
    cells; there it is 200 wide so every figure is printed whole.
    """
    return _Console(file=sys.stdout, width=None if sys.stdout.isatty() else 200)


@contextmanager
def progress(description: str, total: int, unit: str = "") -> Iterator[Callable[[int], None]]:
    """Yield ``advance(n)``. On a terminal a live bar; elsewhere silence, then one line at the end."""
    out = Console(file=sys.stderr)
    t0 = time.monotonic()
    done = [0]
    if out.is_terminal:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=out, transient=True) as bar:
            task = bar.add_task(description, total=total)

            def advance(n: int = 1) -> None:
                done[0] += n
                bar.advance(task, n)

            yield advance
    else:
        def advance(n: int = 1) -> None:
            done[0] += n

        yield advance
    out.print(f"{description}: {done[0]}/{total}{(' ' + unit) if unit else ''} in {time.monotonic() - t0:.1f} s",
              highlight=False)
