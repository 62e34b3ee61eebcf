"""One interface for every law: ``reset()``, ``step(inputs, dt_s)``, one ``ControlStatus``.

Every registered law is stepped here with the same ``ControlInputs`` and must report the same
record type; the pitch loop gets its law from the registry. The flight computer's and the
tools' source is read too: nobody asks a status record what it is (``isinstance``, ``hasattr``,
``getattr``) or branches on a law's name.
"""

from __future__ import annotations

import ast
import math

import numpy as np
import pytest
from law_inputs import law_inputs
from paths import ROOT

from autopilot.laws import LAWS, make_law
from autopilot.laws.base import ControlStatus, PitchLaw
from autopilot.loop.pitch_loop import CONTROLLERS, PitchLoop
from autopilot.params import ParamTable

DT = 1.0 / 64.0
NAME_MAX = 10  # NAMED_VALUE_FLOAT name length
# A short flight of samples: tracking errors of both signs, one sample at sigma = 0.
SAMPLES = [(0.03, 0.05, 0.01, 0.02), (0.02, -0.01, 0.01, 0.02), (0.0, 0.0, 0.0, 0.0),
           (-0.04, 0.1, 0.0, -0.03), (0.01, 0.02, 0.03, 0.0)]


def _fields(s: ControlStatus) -> tuple:
    return (s.u_rad, s.du_dt_rad_s, s.sigma, s.dsigma, *s.term_values)


def _fly(law: PitchLaw, samples=SAMPLES) -> list[tuple]:
    out = []
    for sample in samples:
        u = law.step(law_inputs(*sample), DT)
        out.append((u, *_fields(law.status)))
    return out


def test_the_registry_is_what_the_flight_computer_flies():
    assert tuple(LAWS) == CONTROLLERS and CONTROLLERS[0] == "hybrid"  # the default first
    for name, law in LAWS.items():
        assert issubclass(law, PitchLaw) and law.name == name
        loop = PitchLoop(controller=name)
        assert type(loop.law) is law and loop.law.params is loop.params


@pytest.mark.parametrize("name", LAWS)
def test_every_law_steps_the_same_inputs_and_reports_one_record(name):
    law = make_law(name)
    assert law.status is None
    for sample in SAMPLES:
        u = law.step(law_inputs(*sample), DT)
        s = law.status
        assert type(s) is ControlStatus
        assert s.u_rad is u and type(u) is float
        assert all(type(v) is float and math.isfinite(v) for v in _fields(s)), s
        assert len(s.term_names) == len(s.term_values) and list(s.terms) == list(s.term_names)
        assert all(n.isascii() and 0 < len(n) <= NAME_MAX for n in s.term_names)
    law.reset()
    assert law.status is None


@pytest.mark.parametrize("name", LAWS)
def test_sigma_is_the_sliding_variable_12_of_the_law(name):
    p = ParamTable()
    lam = 1.0 / p["PID_TCONST"] if name == "pid" else p["PTCH_LAMBDA"]  # the PID's angle loop: 1/TCONST
    law = make_law(name, p)
    previous = None
    for theta, q, theta_c, dtheta_c in SAMPLES:
        law.step(law_inputs(theta, q, theta_c, dtheta_c), DT)
        sigma = lam * (theta - theta_c) + (q - dtheta_c)
        assert law.status.sigma == pytest.approx(sigma, rel=1e-12, abs=1e-15)
        assert law.status.dsigma == pytest.approx(0.0 if previous is None else sigma - previous, abs=1e-12)
        previous = sigma


@pytest.mark.parametrize("name", LAWS)
def test_engagement_is_bumpless_at_zero_error(name):
    law = make_law(name)
    _fly(law)  # some memory (u_dyn, integrator, sigma_{i-1}) ...
    law.reset()  # ... forgotten
    assert law.step(law_inputs(0.1, 0.0, 0.1, 0.0), DT) == 0.0
    assert law.status.du_dt_rad_s == 0.0 and law.status.sigma == 0.0 and law.status.dsigma == 0.0


@pytest.mark.parametrize("name", LAWS)
def test_reset_restores_identical_behaviour(name):
    law = make_law(name)
    first = _fly(law)
    law.reset()
    assert np.array(_fly(law)).tobytes() == np.array(first).tobytes()
    assert np.array(_fly(make_law(name))).tobytes() == np.array(first).tobytes()  # as a new law


@pytest.mark.parametrize("name", LAWS)
def test_float_and_array_paths_are_bit_identical(name):
    rng = np.random.default_rng(11)
    n_runs, n_steps = 6, 150
    inputs = rng.normal(0.0, [0.05, 0.1, 0.05, 0.05], (n_steps, n_runs, 4))
    inputs[40:60] *= 20.0  # excursions beyond U_M (the -K2 u branch) and the PID's saturation
    inputs[70, :, 0] = 0.0  # sigma exactly at the sign(0) = 0 branch for some samples
    inputs[70, :, 1] = inputs[70, :, 3]
    inputs[70, :, 2] = 0.0
    k1 = rng.uniform(0.3, 2.0, n_runs)
    k2 = rng.uniform(0.2, 0.6, n_runs)
    eas = rng.uniform(100.0, 300.0, n_runs)
    vec = make_law(name)
    singles = [make_law(name) for _ in range(n_runs)]
    for k in range(n_steps):
        th, q, thc, dthc = (inputs[k, :, j] for j in range(4))
        vec.step(law_inputs(th, q, thc, dthc, k1, k2, eas), DT)
        arrays = [np.broadcast_to(v, (n_runs,)) for v in _fields(vec.status)]
        for r, c in enumerate(singles):
            c.step(law_inputs(float(th[r]), float(q[r]), float(thc[r]), float(dthc[r]), float(k1[r]),
                              float(k2[r]), float(eas[r])), DT)
            floats = _fields(c.status)
            assert all(type(v) is float for v in floats)
            assert np.array(floats).tobytes() == np.array([a[r] for a in arrays]).tobytes(), (name, k, r)


@pytest.mark.parametrize("name", LAWS)
@pytest.mark.parametrize("dt_s", [0.0, -0.01, math.inf, math.nan, 2.0])
def test_a_bad_dt_is_rejected_naming_it(name, dt_s):
    with pytest.raises(ValueError, match=r"dt_s must be in \[1e-06, 1\] s"):
        make_law(name).step(law_inputs(0.01, 0.0, 0.0, 0.0), dt_s)


# ---------------------------------------------------------------- the source: no asking, no names

READERS = ["autopilot", "tools"]
"""Everything that reads a status record: the flight computer (pitch loop, ground-station link,
process) and the tools (monitor, replay, report, closed loop, ...)."""
STATUSY = ("status", "ctrl", "controller")


def _introspection(tree: ast.AST) -> list[str]:
    """``isinstance(x, <...Status>)``, and ``getattr``/``hasattr`` of something named like a status."""
    out = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.args):
            continue
        fn = node.func.id
        if fn in ("isinstance", "issubclass") and len(node.args) == 2:
            names = {n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)}
            names |= {n.attr for n in ast.walk(node.args[1]) if isinstance(n, ast.Attribute)}
            if any(n.endswith("Status") for n in names):
                out.append(f"line {node.lineno}: {ast.unparse(node)}")
        elif fn in ("getattr", "hasattr") and any(w in ast.unparse(node.args[0]).lower() for w in STATUSY):
            out.append(f"line {node.lineno}: {ast.unparse(node)}")
    return out


def _law_name_branches(tree: ast.AST) -> list[str]:
    """Comparisons with a registered law's name (``controller == "pid"``)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            if any(isinstance(o, ast.Constant) and o.value in LAWS for o in operands):
                out.append(f"line {node.lineno}: {ast.unparse(node)}")
    return out


def _sources():
    for folder in READERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            yield path.relative_to(ROOT), ast.parse(path.read_text(), str(path))


def test_no_code_asks_a_status_record_what_it_is():
    bad = [f"{path}: {hit}" for path, tree in _sources() for hit in _introspection(tree)]
    assert not bad, "read the one ControlStatus instead of asking it:\n" + "\n".join(bad)


def test_no_code_branches_on_a_law_name():
    bad = [f"{path}: {hit}" for path, tree in _sources() for hit in _law_name_branches(tree)]
    assert not bad, "look the law up in autopilot.laws.LAWS instead:\n" + "\n".join(bad)


def test_the_source_checks_catch_what_they_are_for():
    old = ast.parse(
        "rate = getattr(ctrl, 'du_dyn', 0.0 * u)\n"
        "if isinstance(loop.controller, PidStatus): pass\n"
        "if s.controller is not None and hasattr(s.controller, 'sigma'): pass\n"
        "if isinstance(ctrl, (PitchStatus, status.PidStatus)): pass\n"
        "if self.controller_name == 'pid': pass\n"
        "if 'relay' != law: pass\n")
    assert len(_introspection(old)) == 4
    assert len(_law_name_branches(old)) == 2
    fine = ast.parse("x = getattr(msg, 'pitch', None)\nif isinstance(msg.name, bytes): pass\n"
                     "if mode == 'hybrid-ish': pass\n")
    assert _introspection(fine) == [] and _law_name_branches(fine) == []
