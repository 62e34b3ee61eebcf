"""Parameters kept in a file across restarts (``pitchloop autopilot --params FILE``).

The format is MAVProxy's (pymavlink ``mavparm``): one ``NAME VALUE`` a line, ``#`` starts a
comment (also after a value), blank lines are ignored, and ``NAME,VALUE`` (Mission Planner's
export) is read too. So a file MAVProxy wrote with ``param save FILE`` loads here, and a file
written here loads in MAVProxy with ``param load FILE`` (which is PARAM_SETs to the vehicle).

Values are read at float32 precision, the precision they travel at (``_number``).
Reading is strict: the file is the vehicle's own parameter store, so a line that is not
``NAME VALUE``, names no parameter, or holds a value outside the parameter's range stops the
start with ``FILE:LINE: why`` instead of flying a half-read set (MAVProxy's ``param load``
can skip such a line because the vehicle it sends to still has a complete set). Names in
any case; a line for a parameter given twice: the last one counts, as MAVProxy's loader does.
A missing file is an empty store: the defaults fly and the first accepted change creates it.
Its values together must lie in the validated region (``autopilot/param_region.py``): the file
is judged whole, whatever the order of its lines. MAVProxy's ``param load`` is one PARAM_SET a
line, each judged as the combination it makes, so a file valid as a whole can be refused part
way when a line raises a term before another line lowers one. The score is a sum of one term
per parameter, so a second ``param load`` of a valid file takes the lines the first refused
(every lowered term is in by then); or give it at start with ``--params``.

Shipped sets (``pitchloop tune``'s results) are named instead of a path: ``--params
tuned-hybrid``. Each airframe has its own: Delilah's (the paper's schedule) in
``autopilot/param_sets/``, a shipped airframe's in ``autopilot/param_sets/AIRCRAFT/``, chosen by
the schedule flown. A path that exists wins over a name; a shipped set is read, never written.

Writing is atomic (a temporary file in the same directory, flushed to disk, then
``os.replace``), so a crash or a power cut leaves the old file or the new one, never half of one.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

from autopilot.gcs.params import wire_to_value
from autopilot.params import ParamSpec, ParamTable, parse_overrides
from autopilot.scheduler import PAPER_SCHEDULE, shipped_schedule_names


def parse_param_text(text: str, source: str = "<params>", specs: Mapping[str, ParamSpec] | None = None,
                     check_region: bool = True) -> dict[str, float]:
    """``NAME VALUE`` lines -> {NAME: value}, every value validated through a ``ParamTable``
    (``specs``: an airframe's ranges); ValueError ``source:line: why`` at the first bad line, or
    ``source: why`` when the file's values together lie outside the validated region (judged on
    the whole file, not line by line: a file may pass through any order of its lines)."""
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


PARAM_SETS_DIR = Path(__file__).with_name("param_sets")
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
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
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
    lines = ["# pitchloop parameters (NAME VALUE; MAVProxy's param save/load format)"]
    for name, value in params.items():
        text = str(int(value)) if integer(name) else repr(float(value))
        lines.append(f"{name:<16} {text}")
    return "\n".join(lines) + "\n"


def write_param_file(path: str | Path, table: ParamTable) -> None:
    """Write every parameter of ``table`` to ``path`` atomically."""
    p = Path(path)
    text = format_param_file(table, lambda name: table.spec(name).integer)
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


class ParamStore:
    """Saves ``table`` to ``path`` whenever it has changed (``table.version``) since the last save.

    The flight computer calls ``sync`` once a poll, after the ground stations' PARAM_SETs: an
    accepted change is on disk within one poll (5 ms). A failed write is reported through
    ``log`` and tried again at the next change; it never stops the flight.
    """

    def __init__(self, path: str | Path, table: ParamTable, log: Callable[[str], None] = print) -> None:
        self.path = Path(path)
        self.table = table
        self.log = log
        self.saved_version = table.version
        self.saves = 0

    def sync(self) -> bool:
        """Save if changed; True when a save happened."""
        if self.table.version == self.saved_version:
            return False
        self.saved_version = self.table.version
        try:
            write_param_file(self.path, self.table)
        except OSError as e:
            self.log(f"parameters not saved to {self.path}: {e}")
            return False
        self.saves += 1
        return True
