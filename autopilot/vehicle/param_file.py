"""Parameters kept in a file across restarts (``pitchloop autopilot --params FILE``).

MAVProxy's ``NAME VALUE`` format, read strictly and whole, judged against the validated region,
written atomically with a checked end line; shipped sets are named, never written.
Details: docs/gcs.md, section "Module notes: autopilot/vehicle/param_file.py".
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import stat
import tempfile
import threading
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path

from autopilot.gcs.params import wire_to_value
from autopilot.loop.scheduler import PAPER_SCHEDULE, shipped_schedule_names
from autopilot.params import ParamSpec, ParamTable, parse_overrides

HEADER = "# pitchloop parameters (NAME VALUE; MAVProxy's param save/load format; the last line counts them)"
"""The first line of a file written here: its last line is then ``end_line`` of what precedes it."""
_END = re.compile(r"^# end: (\d+) parameters, crc32 ([0-9a-f]{8})$")
MAX_FILE_BYTES = 256 * 1024
"""Largest parameter file read (a full set is about 1.5 kB): a device or a huge file is refused unread."""


def end_line(body: str) -> str:
    """The line that closes a file written whole: the count of its NAME VALUE lines and the CRC-32 of ``body``."""
    count = sum(1 for raw in body.splitlines() if raw.split("#", 1)[0].strip())
    return f"# end: {count} parameters, crc32 {zlib.crc32(body.encode('utf-8')):08x}"


def _check_whole(text: str, source: str) -> None:
    """A file that says it was written here (``HEADER``) must end with its ``end_line``."""
    if len(text) >= len("# pitchloop ") and HEADER.startswith(text):
        raise ValueError(f"{source}:1: the file breaks off inside its first line (a save cut short)")
    if not text.startswith(HEADER + "\n"):
        return
    lines = text.splitlines(keepends=True)
    last = lines[-1].rstrip("\n") if lines else ""
    m = _END.match(last)
    if m is None:
        raise ValueError(f"{source}:{len(lines)}: the file breaks off here (cut short: copied or written part "
                         "way); a file written by pitchloop ends with its '# end:' line")
    body = "".join(lines[:-1])
    if end_line(body) != last:
        raise ValueError(f"{source}:{len(lines)}: damaged: the end line says {m.group(1)} parameters, crc32 "
                         f"{m.group(2)}; the file holds {end_line(body)[7:]}")


def parse_param_text(text: str, source: str = "<params>", specs: Mapping[str, ParamSpec] | None = None,
                     check_region: bool = True) -> dict[str, float]:
    """``NAME VALUE`` lines -> {NAME: value}, every value validated through a ``ParamTable``
    (``specs``: an airframe's ranges); ValueError ``source:line: why`` at the first bad line, or
    ``source: why`` when the file's values together lie outside the validated region (judged on
    the whole file, not line by line: a file may pass through any order of its lines); a file
    written here must be whole (``_check_whole``)."""
    _check_whole(text, source)
    check = ParamTable(specs=specs, check_region=False)
    out: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        fields = line.split()
        if len(fields) != 2:
            raise ValueError(f"{source}:{number}: expected NAME VALUE, got {raw.strip()!r}")
        name, value = fields[0].upper(), fields[1]
        try:
            out[name] = check.set(name, _number(value))
        except KeyError:
            raise ValueError(f"{source}:{number}: unknown parameter {fields[0]!r}") from None
        except ValueError as e:
            raise ValueError(f"{source}:{number}: {e.args[0] if e.args else e}") from None
    why = ParamTable(specs=specs, check_region=check_region).region_violation(check)
    if why:
        raise ValueError(f"{source}: {why}")
    return out


def _number(text: str) -> float | str:
    """A value as the vehicle would hold it had it come in a PARAM_SET: at float32 precision (the
    shortest decimal of the float32), so MAVProxy's ``param save`` line ``PID_REF_EAS 204.199997``
    (float32(204.2) printed with six decimals) reads as 204.2. Not a number: returned as given, for
    the range check to name."""
    try:
        return float(int(text, 16)) if text.lower().startswith("0x") else wire_to_value(float(text))
    except ValueError:
        return text


PARAM_SETS_DIR = Path(__file__).resolve().parent.parent / "param_sets"
"""The shipped parameter sets, one ``NAME.parm`` each (``pitchloop tune``'s results; the defaults stay the paper's)."""


def _sets_dir(schedule: str | Path | None) -> Path | None:
    """Where the shipped sets of a schedule are: the paper's (Delilah) at the top, a shipped
    airframe's in its folder; None for a schedule file of one's own."""
    text = str(schedule or PAPER_SCHEDULE.name)
    if text.lower() == PAPER_SCHEDULE.name:
        return PARAM_SETS_DIR
    names = {name.lower(): name for name in shipped_schedule_names()}
    return PARAM_SETS_DIR / names[text.lower()] if text.lower() in names else None


def shipped_sets(schedule: str | Path | None = None) -> tuple[str, ...]:
    """The names of the parameter sets shipped for a schedule (default the paper's)."""
    folder = _sets_dir(schedule)
    return tuple(sorted(p.stem for p in folder.glob("*.parm"))) if folder else ()


def _bare_name(text: str) -> bool:
    """A name, not a path: no folder and no suffix (how shipped sets are named)."""
    return bool(text) and "/" not in text and os.sep not in text and "." not in text


def shipped_set(given: str | Path, schedule: str | Path | None = None) -> Path | None:
    """The shipped set ``given`` names for the schedule, or None: a bare name (no folder, no suffix)
    with no such file here."""
    text = str(given)
    folder = _sets_dir(schedule)
    if folder is None or Path(text).exists() or not _bare_name(text):
        return None
    path = folder / f"{text}.parm"
    return path if path.is_file() else None


def read_param_file(path: str | Path, specs: Mapping[str, ParamSpec] | None = None,
                    check_region: bool = True) -> dict[str, float]:
    """The values a parameter file holds ({} when it does not exist yet)."""
    p = Path(path)
    try:
        st = p.stat()  # before opening: a FIFO would block the open
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{p}: not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise ValueError(f"{p}: {st.st_size} bytes, more than a parameter file's {MAX_FILE_BYTES}")
        with p.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)  # one more: a file that grew since is refused below
    except FileNotFoundError:
        return {}
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(f"{p}: more than a parameter file's {MAX_FILE_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text parameter file") from None
    return parse_param_text(text, str(p), specs, check_region)


def flight_params(path: str | Path | None, items: list[str] | None, specs: Mapping[str, ParamSpec],
                  schedule: str, *, check_region: bool = True,
                  must_exist: bool = True) -> tuple[ParamTable, dict[str, float]]:
    """The table a command flies, and what the file held: a parameter file's values (``--params
    FILE`` or the name of a set shipped for the schedule) under the ``--param`` overrides (which may
    fix the file), judged as the one combination they make, over the schedule's airframe defaults.
    ``must_exist``: False for the autopilot's store, which a first start creates."""
    if path is not None and not str(path).strip():
        raise ValueError("--params: an empty name: give a parameter file or a shipped set's name")
    source = (shipped_set(path, schedule) or Path(path)) if path is not None else None
    if source is not None and not must_exist and not source.exists() and _bare_name(str(path)):
        raise ValueError(f"--params {path}: neither a file nor a set shipped for schedule {schedule} "
                         f"({', '.join(shipped_sets(schedule)) or 'none shipped'}); a new store is a path: "
                         f"./{path} or {path}.parm")
    if source is not None and must_exist and not source.is_file():
        raise ValueError(f"--params {path}: no such parameter file, nor a set shipped for schedule {schedule} "
                         f"({', '.join(shipped_sets(schedule)) or 'none shipped'})")
    stored = read_param_file(source, specs, check_region=False) if source is not None else {}
    try:
        table = ParamTable({**stored, **parse_overrides(items, specs)}, specs, check_region=check_region)
    except ValueError as e:
        given = [w for w, g in ((f"--params {path}", stored), ("--param", items)) if g]
        if not given:  # the airframe's own defaults: a schedule file to fix, not a set to force
            raise ValueError(f"schedule {schedule}: its parameter defaults: {e}") from None
        hint = " (--allow-unvalidated flies it anyway)" if "validated region" in str(e) else ""
        raise ValueError(f"{' and '.join(given)}: {e}{hint}") from None
    return table, stored


def format_param_file(params: Mapping[str, float], integer: Callable[[str], bool] = lambda name: False) -> str:
    """The file's text: a header comment, then ``NAME VALUE`` in table order, each value the
    shortest decimal that reads back as the same double (integers without a decimal point)."""
    lines = [HEADER]
    for name, value in params.items():
        text = str(int(value)) if integer(name) else repr(float(value))
        lines.append(f"{name:<16} {text}")
    body = "\n".join(lines) + "\n"
    return body + end_line(body) + "\n"


def write_param_file(path: str | Path, table: ParamTable) -> None:
    """Write every parameter of ``table`` to ``path`` atomically."""
    _write_atomically(Path(path), format_param_file(table, lambda name: table.spec(name).integer))


def _write_atomically(p: Path, text: str) -> None:
    """``text`` to ``p`` through a synced temporary file renamed over it: the file is the old or the new."""
    try:
        mode = p.stat().st_mode & 0o777  # keep the file's permissions (mkstemp's are 0600)
    except FileNotFoundError:
        mode = 0o644
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


SAVE_RETRY_S = 1.0
"""A failed save is tried again this long after (the full disk freed, the directory writable again)."""


class ParamStore:
    """Saves ``table`` to ``path`` whenever it has changed (``table.version``) since the last save.

    The flight computer calls ``sync(now_s)`` once a poll, after the ground stations' PARAM_SETs. The
    write (a synced temporary file renamed over the old one: 4-13 ms on ext4, more on an SD card) is a
    writer thread's, so it never costs the loop a frame: ``sync`` only formats the text of a new
    version and hands it over, and takes back what finished. An accepted change is on disk a write
    later; changes made meanwhile are written together, the latest values. A failed write never stops
    the flight: it is reported through ``report(severity, text)`` (the flight computer's: stderr, every
    ground station's STATUSTEXT) and tried again every SAVE_RETRY_S until it succeeds, which is
    reported too. ``close`` waits for the last write. A write killed part way leaves a temporary file:
    removed when the store opens.
    """

    def __init__(self, path: str | Path, table: ParamTable,
                 report: Callable[[str, str], None] = lambda severity, text: None) -> None:
        self.path = Path(path)
        self.table = table
        self.report = report
        self.saved_version = table.version
        self.saves = 0
        self.failures = 0
        self.failing: str | None = None
        """Why the last save failed (None: the file holds the table, or will at the next change)."""
        self._retry_s = -math.inf
        self._reported = -1
        self._in_flight: int | None = None
        """The version the writer holds (None: it is idle)."""
        self._job: tuple[int, str] | None = None
        self._result: tuple[int, str | None] | None = None
        """(version, why it failed or None) of the write that finished, for the next ``sync``."""
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.removed_temporaries = self._remove_temporaries()

    def _remove_temporaries(self) -> int:
        """Temporary files of writes killed part way (``write_param_file``'s names): removed."""
        n = 0
        for tmp in self.path.parent.glob(f".{self.path.name}.*.tmp"):
            with contextlib.suppress(OSError):
                tmp.unlink()
                n += 1
        return n

    def sync(self, now_s: float) -> bool:
        """Take back the write that finished (reported if it failed, or succeeded after failures) and hand a
        changed table to the writer (after a failure, once SAVE_RETRY_S has passed); True when a save finished."""
        with self._cond:
            result, self._result = self._result, None
            if result is not None:
                self._in_flight = None
        saved = result is not None and self._finished(*result, now_s)
        version = self.table.version
        if self._in_flight is not None or self._closed or version == self.saved_version \
                or (version == self._reported and now_s < self._retry_s):
            return saved  # a new change is tried at once; only the retries of one wait
        text = format_param_file(self.table, lambda name: self.table.spec(name).integer)
        with self._cond:
            self._in_flight = version
            self._job = (version, text)
            if self._thread is None:
                self._thread = threading.Thread(target=self._write_loop, name="param-store", daemon=True)
                self._thread.start()
            self._cond.notify_all()
        return saved

    def _finished(self, version: int, why: str | None, now_s: float) -> bool:
        if why is not None:
            self.failures += 1
            self._retry_s = now_s + SAVE_RETRY_S
            if self.failing != why or self._reported != version:  # each new change hears it, not each retry
                self._reported = version
                self.report("error", f"parameters NOT stored in {self.path}: {why}; in force until exit, "
                                     f"retrying every {SAVE_RETRY_S:g} s")
            self.failing = why
            return False
        self.saved_version = version
        self.saves += 1
        if self.failing is not None:
            self.report("notice", f"parameters stored in {self.path} after {self.failures} failed saves")
            self.failing = None
        return True

    def _write_loop(self) -> None:
        while True:
            with self._cond:
                while self._job is None and not self._closed:
                    self._cond.wait()
                if self._job is None:
                    return
                (version, text), self._job = self._job, None
            try:
                _write_atomically(self.path, text)
                why = None
            except OSError as e:
                why = e.strerror or str(e)
            with self._cond:
                self._result = (version, why)
                self._cond.notify_all()

    def settle(self, timeout_s: float = 10.0) -> bool:
        """Wait until the writer has finished what it holds (True), at most ``timeout_s``; the next
        ``sync`` takes the result."""
        with self._cond:
            return self._cond.wait_for(lambda: self._in_flight is None or self._result is not None, timeout_s)

    def close(self, now_s: float = math.inf, timeout_s: float = 10.0) -> None:
        """Write what has changed (failures reported as ever) and stop the writer: at exit. The write in
        flight is waited for first, so what close does (and counts) does not depend on the writer's speed."""
        self.settle(timeout_s)
        for _ in range(2):  # the change written, then what a retry or a change meanwhile handed over
            self.sync(now_s)
            self.settle(timeout_s)
        self.sync(now_s)  # takes the last result: reported as ever
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
