"""Zero-order-hold matrices pinned as exact float hex, so golden figures do not depend on BLAS.

``sim_bridge.plant.zoh`` calls ``scipy.linalg.expm``, whose last bits come from the BLAS
kernel OpenBLAS picks for the CPU (measured here: five kernels, four different sets of
Ad/Bd, apart by up to 0.74 eps * max|entry|). Everything the world computes after the
discretisation is IEEE arithmetic in a fixed order, so with Ad and Bd pinned the world's
numbers are the same on every x86-64 CPU and a golden digest can be compared bit for bit.

``data/zoh_pinned.json`` holds, per flight point, the exact inputs (A, B, dt) and the
outputs (Ad, Bd) of ``zoh``, every number as ``float.hex``. They were computed with
``OPENBLAS_CORETYPE=Haswell`` (numpy 2.4.6, scipy-openblas 0.3.31): the kernel the golden
digests of tests/sim_bridge/test_world_fast_path.py were recorded with. To regenerate (only together
with an intended change of the plant's numbers, and the digests with it):

    OPENBLAS_CORETYPE=Haswell python tests/pinned_zoh.py
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

FIXTURE = Path(__file__).resolve().parent / "data" / "zoh_pinned.json"


def _hex(a: np.ndarray) -> list[list[str]]:
    return [[float(v).hex() for v in row] for row in np.asarray(a, dtype=np.float64)]


def _unhex(rows: list[list[str]]) -> np.ndarray:
    return np.array([[float.fromhex(v) for v in row] for row in rows], dtype=np.float64)


def load_pinned() -> dict[str, dict]:
    """Per point name: ``dt_s`` (float) and ``A``, ``B``, ``Ad``, ``Bd`` (float64 arrays)."""
    raw = json.loads(FIXTURE.read_text())["points"]
    return {name: {"dt_s": float.fromhex(p["dt_s"]), **{k: _unhex(p[k]) for k in ("A", "B", "Ad", "Bd")}}
            for name, p in raw.items()}


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def make_pinned_zoh() -> Callable[[np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray]]:
    """A drop-in for ``sim_bridge.plant.zoh`` that returns the pinned matrices.

    It answers only for inputs equal bit for bit to a pinned (A, B, dt) and raises otherwise,
    so a test cannot silently fall back to this machine's expm.
    """
    pinned = load_pinned()

    def pinned_zoh(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        for p in pinned.values():
            if dt_s == p["dt_s"] and _same_bits(A, p["A"]) and _same_bits(B, p["B"]):
                return p["Ad"].copy(), p["Bd"].copy()
        raise LookupError(f"no pinned zero-order hold for these A, B and dt_s={dt_s!r}")

    return pinned_zoh


def write_fixture() -> None:
    """Compute the fixture with this machine's expm (see the module docstring for the kernel)."""
    from sim_bridge.envelope import POINT_A, POINT_B
    from sim_bridge.plant import Plant
    from sim_bridge.servo import SERVO_RATE_HZ

    points = {}
    for name, point in (("a", POINT_A), ("b", POINT_B)):
        plant = Plant(point, 1.0 / SERVO_RATE_HZ)
        points[name] = {"dt_s": plant.dt_s.hex(), "A": _hex(plant.Ac), "B": _hex(plant.Bc),
                        "Ad": _hex(plant.Ad), "Bd": _hex(plant.Bd)}
    FIXTURE.parent.mkdir(exist_ok=True)
    text = json.dumps({"about": "see tests/pinned_zoh.py", "points": points}, indent=1)
    # one matrix row a line
    text = re.sub(r"\[\s+(\"[^\]]*?)\s+\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text)
    FIXTURE.write_text(text + "\n")


if __name__ == "__main__":
    write_fixture()
