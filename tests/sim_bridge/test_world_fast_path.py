"""The single-run float path of the simulated world gives the numpy path's bits.

At n_runs = 1 SimWorld runs on Python floats: the servo's integer logic in a loop
(``StepperServo._run_one``), the plant's multiply-adds on floats (``Plant._run_one``),
the servo inputs of a frame (``world._servo_inputs``) and the sensors' maths
(``Sensors.measure``'s float path). Each does the same IEEE operations in the same order
as the array code, so it must reproduce it exactly. Checked here bit for bit (dtype,
shape and bytes, so -0.0 against 0.0 counts as a difference):
- each float path against its array path, on inputs that reach the corners
  (reversals, saturation, the half-step dead band, signed zeros, infinities);
- a whole world against the per-substep numpy loop SimWorld ran before the float path
  (``_reference_run``), for every noise profile, with a bias and a gust;
- n_runs = 1 against each run of an n_runs = 3 world (and closed loop) given identical
  inputs, which holds where the runs draw no noise (noise "none");
- golden digests recorded with the numpy implementation before the float path. Those are
  figures from another machine, so the one input that depends on the CPU, the plant's
  zero-order hold (``scipy.linalg.expm``, whose last bits come from the BLAS kernel), is
  pinned for them (tests/pinned_zoh.py): downstream of it everything is IEEE arithmetic in
  a fixed order, so the digests hold bit for bit on any x86-64 CPU.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from pinned_zoh import load_pinned, make_pinned_zoh

import sim_bridge.plant
from autopilot.wire.frames import SERVO_LIMIT_RAD, ActuatorCommand
from sim_bridge.disturbances import OneMinusCosineGust, no_gust
from sim_bridge.envelope import POINT_A, POINT_B
from sim_bridge.plant import Plant
from sim_bridge.sensors import Sensors
from sim_bridge.servo import SERVO_RATE_HZ, STEP_RAD, StepperServo
from sim_bridge.world import SUBSTEPS, SimWorld, _servo_inputs
from tools.closed_loop import run_closed_loop

# Every figure here is computed from Plant's Ad and Bd, whose last bits depend on the BLAS
# kernel: CI runs this module again under a second kernel (.ci/run).
pytestmark = pytest.mark.float_sensitive

FIELDS = ("time_boot_ms", "pitch_rad", "pitchspeed_rad_s", "press_abs_hpa", "press_diff_hpa",
          "temperature_cdegc", "airspeed_m_s", "alt_m", "climb_m_s")
N_FRAMES = 160
GUST = OneMinusCosineGust(8.0, 0.5, 1.0)  # active from 0.5 s to 1.5 s of the 2.5 s sequence
X0 = np.array([[1.0, -0.5, 3.0, 0.02, -0.01], [0.0, 0.3, -2.0, -0.01, 0.05], [-2.0, 0.1, 0.5, 0.0, 0.0]])


def _same(a, b) -> bool:
    """Bit-identical: same type, dtype, shape and bytes."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return type(a) is type(b) and np.asarray(a).tobytes() == np.asarray(b).tobytes()


def _as_run_array(name: str, value):
    """A one-run float-path field (a Python float, or int for the temperature) as the (1,) array the
    array path gives; checks it is that Python type."""
    if name == "time_boot_ms" or isinstance(value, np.ndarray):
        return value
    assert type(value) is (int if name == "temperature_cdegc" else float), (name, value)
    return np.array([value], dtype=np.int64 if name == "temperature_cdegc" else np.float64)


def _assert_frames_same(frames, ref_frames, run=None):
    assert len(frames) == len(ref_frames)
    for k, (f, r) in enumerate(zip(frames, ref_frames, strict=True)):
        for name in FIELDS:
            got, want = _as_run_array(name, getattr(f, name)), getattr(r, name)
            if run is not None and name != "time_boot_ms":
                want = want[run : run + 1]
            assert _same(got, want), (k, name, got, want)


def _assert_logs_same(log, ref_log, run=None):
    assert log.keys() == ref_log.keys()
    for name, want in ref_log.items():
        if run is not None and name != "time_s":
            want = want[run : run + 1]
        assert _same(log[name], want), name


def _commands(n_frames: int = N_FRAMES, seed: int = 0) -> list[tuple[float, float]]:
    """(u, du/dt) per frame: steps, reversals (also within a stop), ramps into the travel limit,
    saturation, random ramps, and commands on the half-step dead band."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_frames):
        if k < 15:
            c = (0.1, 0.0)
        elif k < 30:
            c = (-0.05, 0.0)
        elif k < 45:
            c = (0.02 if (k // 2) % 2 else -0.02, 0.0)
        elif k < 60:
            c = (0.4, 5.0)  # crosses 0.446 rad within the frame: clipped from one substep on
        elif k < 75:
            c = (1.0, 0.0)
        elif k < 90:
            c = (-1.0, -3.0)
        elif k < 120:
            c = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-30.0, 30.0)))
        elif k < 145:
            j = k - 120
            c = ((j % 7 - 3) * 0.5 * STEP_RAD + (j % 3 - 1) * 1e-12, (j % 5 - 2) * 0.05)
        else:
            c = (0.0, float(rng.uniform(-1.0, 1.0)))
        out.append(c)
    return out


def _command(c: tuple[float, float], k: int, n: int) -> ActuatorCommand:
    """The frame's command in the forms callers use: floats, float64 arrays, numpy scalars."""
    u, du = c
    form = k % 3
    if form == 0:
        return ActuatorCommand(u, du)
    if form == 1:
        return ActuatorCommand(np.full(n, u), np.full(n, du))
    return ActuatorCommand(np.float64(u), du)


class _ArraySensors(Sensors):
    """Sensors that always take the array path, as every run count did before the float path."""

    @staticmethod
    def _float_path(*values):
        return None


def _reference_run(point, noise, seed, bias, gust, x0, commands):
    """The array-path loop SimWorld ran before the float path: per substep, numpy on (1,) arrays."""
    plant = Plant(point, 1.0 / SERVO_RATE_HZ, 1)
    servo = StepperServo(1)
    sensors = _ArraySensors(1, noise, seed)
    if x0 is not None:
        plant.reset(x0)
    log = {name: [] for name in ("time_s", "theta_rad", "q_rad_s", "x", "v_rad", "u_rad")}

    def log_frame(k):
        log["time_s"].append(k * 1_000_000 // 64 / 1e6)
        log["theta_rad"].append(plant.theta_rad.copy())
        log["q_rad_s"].append(plant.q_rad_s.copy())
        log["x"].append(plant.x.copy())
        log["v_rad"].append(servo.v_rad)

    prev_x3 = plant.x[:, 2].copy()
    climb = np.zeros(1)
    sensors.record(plant.theta_rad, plant.q_rad_s)
    log_frame(0)
    frames = []
    for k, c in enumerate(commands):
        x = plant.x
        frames.append(sensors.measure(k, point.altitude_ft + x[:, 2], point.airspeed_ft_s + x[:, 0], climb))
        u0 = np.broadcast_to(np.asarray(c.u_rad, dtype=float), (1,))
        du = np.broadcast_to(np.asarray(c.du_rad_s, dtype=float), (1,))
        cmd = ActuatorCommand(u0, du)
        log["u_rad"].append(u0.copy())
        t0 = k * 1_000_000 // 64 / 1e6
        for j in range(SUBSTEPS):
            v = servo.sample(cmd.at(j / SERVO_RATE_HZ))
            plant.step(v, np.full(1, bias), np.full(1, gust(t0 + j / SERVO_RATE_HZ)))
            sensors.record(plant.theta_rad, plant.q_rad_s)
        x3 = plant.x[:, 2]
        climb = (x3 - prev_x3) * 64
        prev_x3 = x3.copy()
        log_frame(k + 1)
    x = plant.x
    frames.append(sensors.measure(len(commands), point.altitude_ft + x[:, 2], point.airspeed_ft_s + x[:, 0], climb))
    arrays = {"time_s": np.asarray(log["time_s"])}
    for name in ("theta_rad", "q_rad_s", "v_rad", "u_rad", "x"):
        arrays[name] = np.stack(log[name], axis=1)
    return frames, arrays


def _world_run(point, n, noise, seed, bias, gust, x0, commands):
    w = SimWorld(point, n, noise, seed, bias, gust, x0)
    frames = []
    for c in commands:
        frames.append(w.sensor_frame())
        w.advance(c)
    frames.append(w.sensor_frame())
    return w, frames


# --------------------------------------------------------------------------- components


def _servo_sequences():
    rng = np.random.default_rng(3)
    half = 0.5 * STEP_RAD
    crafted = ([0.035] * 12 + [-0.035] * 20 + [0.0] * 5 + [0.05] * 20 + ([0.0] * 10 + [0.07] * 10) * 3
               + [1.0] * 140 + [-1.0] * 300 + [half, -half, half * (1 + 1e-15), -half * (1 - 1e-15)] * 8
               + [math.inf] * 5 + [-math.inf] * 5 + [-0.0, 0.0] * 4 + [SERVO_LIMIT_RAD, -SERVO_LIMIT_RAD] * 20)
    return [crafted, rng.uniform(-0.5, 0.5, 800).tolist(), (rng.integers(-130, 131, 800) * half).tolist()]


@pytest.mark.parametrize("seq", _servo_sequences(), ids=["crafted", "uniform", "half-steps"])
@pytest.mark.parametrize("stop_samples", [16, 0, 3])
def test_servo_float_loop_matches_numpy_sample(seq, stop_samples):
    fast, ref = StepperServo(1, stop_samples=stop_samples), StepperServo(1, stop_samples=stop_samples)
    for i in range(0, len(seq) - SUBSTEPS + 1, SUBSTEPS):
        frame = seq[i : i + SUBSTEPS]
        v = fast.run(frame)
        v_ref = [ref.sample(np.full(1, u)) for u in frame]
        assert all(type(x) is float for x in v)
        assert _same(np.array(v), np.concatenate(v_ref))
        for name in ("steps", "last_direction", "stop_left", "reversals"):
            assert _same(getattr(fast, name), getattr(ref, name)), name
    assert fast.reversals[0] > 0 or stop_samples == 3


def test_servo_run_with_a_nan_matches_the_numpy_path():
    fast, ref = StepperServo(1), StepperServo(1)
    seq = [0.035] * 8 + [0.01, math.nan, 0.02, 0.0, 0.0, -0.1, 0.1, 0.2] + [0.05] * 16
    with np.errstate(invalid="raise"):
        for i in range(0, len(seq), SUBSTEPS):
            v = fast.run(seq[i : i + SUBSTEPS])
            v_ref = [float(ref.sample(u)[0]) for u in seq[i : i + SUBSTEPS]]
            assert _same(np.array(v), np.array(v_ref))
    for name in ("steps", "last_direction", "stop_left", "reversals"):
        assert _same(getattr(fast, name), getattr(ref, name)), name


def test_servo_run_on_arrays_matches_sample():
    rng = np.random.default_rng(5)
    u = rng.uniform(-0.3, 0.3, (40, 3))
    a, b = StepperServo(3), StepperServo(3)
    v = a.run(u)
    assert _same(v, np.stack([b.sample(row) for row in u]))
    assert _same(a.reversals, b.reversals)


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_plant_float_path_matches_array_step(point):
    rng = np.random.default_rng(11)
    fast, ref = Plant(point, 1.0 / SERVO_RATE_HZ), Plant(point, 1.0 / SERVO_RATE_HZ)
    x0 = rng.normal(0.0, 1.0, (1, 5))
    fast.reset(x0)
    ref.reset(x0)
    for k in range(200):
        v = rng.normal(0.0, 0.1, SUBSTEPS).tolist()
        g = (rng.normal(0.0, 5.0, SUBSTEPS) if k % 2 else np.zeros(SUBSTEPS)).tolist()
        bias = float(rng.normal(0.0, 0.05)) if k % 3 else 0.0
        pitch = fast.run(v, bias, g)
        for j in range(SUBSTEPS):
            x = ref.step(np.full(1, v[j]), np.full(1, bias), np.full(1, g[j]))
            assert _same(np.array(pitch[j]), np.concatenate([point.theta_trim_rad + x[:, 3], x[:, 4]]))
        assert _same(fast.x, ref.x)
        if k % 5 == 0:  # single float steps take the float path too
            fast.step(v[0], bias, g[0])
            ref.step(np.full(1, v[0]), np.full(1, bias), np.full(1, g[0]))
            assert _same(fast.x, ref.x)


def test_plant_float_path_keeps_signed_zeros():
    # At rest with zero inputs every sum is of signed zeros: the sign of each must match.
    fast, ref = Plant(POINT_A, 1.0 / SERVO_RATE_HZ), Plant(POINT_A, 1.0 / SERVO_RATE_HZ)
    for x0 in (0.0, -0.0):
        fast.reset(x0)
        ref.reset(x0)
        for v, g in ((0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0)):
            fast.run([v] * SUBSTEPS, -0.0, [g] * SUBSTEPS)
            for _ in range(SUBSTEPS):
                ref.step(np.full(1, v), np.full(1, -0.0), np.full(1, g))
            assert _same(fast.x, ref.x)


def test_plant_x_read_then_changed_in_place_is_the_state():
    # On the float path x is built when read; a change made to it in place must count.
    fast, ref = Plant(POINT_A, 1.0 / SERVO_RATE_HZ), Plant(POINT_A, 1.0 / SERVO_RATE_HZ, 2)
    fast.run([0.01] * SUBSTEPS, 0.0, [0.0] * SUBSTEPS)
    for _ in range(SUBSTEPS):
        ref.step(0.01)
    fast.x[0, 3] += 0.1
    ref.x[:, 3] += 0.1
    fast.run([0.0] * SUBSTEPS, 0.0, [0.0] * SUBSTEPS)
    for _ in range(SUBSTEPS):
        ref.step(0.0)
    assert _same(fast.x, ref.x[:1])


def test_servo_inputs_match_actuator_command_at():
    rng = np.random.default_rng(2)
    cases = [(float(u), float(du)) for u, du in zip(rng.uniform(-1.0, 1.0, 3000), rng.uniform(-80.0, 80.0, 3000),
                                                     strict=True)]
    L = SERVO_LIMIT_RAD
    cases += [(L, 0.0), (-L, 0.0), (L, 1.0), (-L, -1.0), (0.0, 0.0), (-0.0, 0.0), (-0.0, -0.0), (0.0, -0.0),
              (-0.0, 1e-300), (0.4, 5.0), (1e308, 1e308), (-1e308, -1e308), (0.0, 1e308), (L - 1e-17, 1e-15)]
    taus = np.arange(SUBSTEPS) / SERVO_RATE_HZ
    for u, du in cases:
        want = np.array([ActuatorCommand(np.full(1, u), np.full(1, du)).at(t)[0] for t in taus])
        assert _same(np.array(_servo_inputs(u, du)), want), (u, du)


@pytest.mark.parametrize("noise", ["paper-mc", "bounded", "none"])
def test_measure_float_path_matches_array_path(noise):
    rng = np.random.default_rng(4)
    fast, ref = Sensors(1, noise, seed=7), _ArraySensors(1, noise, seed=7)
    # below, at and above the tropopause (36089 ft), negative heights, any speed and climb
    altitudes = np.concatenate([rng.uniform(-3000.0, 60000.0, 300), [11000.0 / 0.3048, 0.0, -0.0, 36089.0]])
    for k, alt in enumerate(altitudes):
        for _ in range(k % 9 + 1):
            th, q = rng.normal(0.0, 0.2, 2)
            fast.record(float(th), float(q))
            ref.record(np.full(1, th), np.full(1, q))
        tas = float(rng.uniform(0.0, 900.0)) if k % 7 else 0.0
        climb = float(rng.normal(0.0, 50.0))
        f = fast.measure(k, float(alt), tas, climb)
        r = ref.measure(k, np.full(1, alt), np.full(1, tas), np.full(1, climb))
        _assert_frames_same([f], [r])


# --------------------------------------------------------------------------- whole world


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
@pytest.mark.parametrize("noise", ["paper-mc", "bounded", "none"])
@pytest.mark.parametrize("disturbed", [False, True], ids=["calm", "bias+gust+x0"])
def test_single_run_world_matches_the_array_reference(point, noise, disturbed):
    bias, gust, x0 = (0.05, GUST, X0[:1]) if disturbed else (0.0, no_gust, None)
    seed = 2 if disturbed else 0
    commands = [_command(c, k, 1) for k, c in enumerate(_commands(seed=seed))]
    world, frames = _world_run(point, 1, noise, seed, bias, gust, x0, commands)
    ref_frames, ref_log = _reference_run(point, noise, seed, bias, gust, x0, commands)
    _assert_frames_same(frames, ref_frames)
    _assert_logs_same(world.log.arrays(), ref_log)
    assert world.servo.reversals[0] > 0


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
@pytest.mark.parametrize("disturbed", [False, True], ids=["calm", "bias+gust"])
def test_single_run_equals_each_run_of_three_without_noise(point, disturbed):
    bias, gust = (-0.03, GUST) if disturbed else (0.0, no_gust)
    commands = _commands(seed=1)
    for run in range(3):
        x0 = np.broadcast_to(X0[run], (3, 5)) if disturbed else None
        three, frames3 = _world_run(point, 3, "none", 0, bias, gust, x0,
                                    [_command(c, k, 3) for k, c in enumerate(commands)])
        one, frames1 = _world_run(point, 1, "none", 0, bias, gust, None if x0 is None else x0[:1],
                                  [_command(c, k, 1) for k, c in enumerate(commands)])
        _assert_frames_same(frames1, frames3, run)
        _assert_logs_same(one.log.arrays(), three.log.arrays(), run)
        for name in ("steps", "last_direction", "stop_left", "reversals"):
            assert _same(getattr(one.servo, name), getattr(three.servo, name)[run : run + 1])
        if not disturbed:
            break  # the three runs are the same run


def test_nan_command_takes_the_array_path_and_matches_the_reference():
    commands = [_command(c, k, 1) for k, c in enumerate(_commands(60))]
    commands[20] = ActuatorCommand(math.nan, 0.0)
    commands[40] = ActuatorCommand(0.1, math.inf)
    with np.errstate(invalid="ignore"):
        world, frames = _world_run(POINT_A, 1, "paper-mc", 0, 0.02, GUST, None, commands)
        ref_frames, ref_log = _reference_run(POINT_A, "paper-mc", 0, 0.02, GUST, None, commands)
    _assert_frames_same(frames, ref_frames)
    _assert_logs_same(world.log.arrays(), ref_log)


@pytest.mark.parametrize("point", ["a", "b"])
def test_closed_loop_single_run_equals_each_run_of_three_without_noise(point):
    from sim_bridge.envelope import get_point

    one = run_closed_loop(get_point(point), runs=1, seed=0, noise="none", bias_rad_s2=0.02)
    three = run_closed_loop(get_point(point), runs=3, seed=0, noise="none", bias_rad_s2=0.02)
    for name in ("theta_rad", "q_rad_s", "theta_c_rad", "dtheta_c_rad_s", "u_rad", "v_rad", "sigma", "x"):
        for run in range(3):
            assert _same(getattr(one, name), getattr(three, name)[run : run + 1]), name
    assert _same(one.time_s, three.time_s)


# --------------------------------------------------------------------------- golden


def _digest(frames, log) -> str:
    h = hashlib.sha256()
    for f in frames:
        for name in FIELDS:
            a = np.asarray(_as_run_array(name, getattr(f, name)))
            h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
    for name in sorted(log):
        a = log[name]
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# Recorded with the all-numpy SimWorld before the float path (commit ca6184e): the float
# path exists for speed and must not move a bit of what the world computes. Change these
# only together with an intended change of the world's numbers (plant, servo, sensors,
# atmosphere, wire rounding), regenerating them with _digest as below and the pinned
# matrices with tests/pinned_zoh.py. The recording machine's expm gave the pinned Ad and Bd
# (OpenBLAS's Haswell kernel reproduces them; the AVX-512 and SSE3 kernels do not), so
# the digests are checked with those matrices injected, the same on every CPU.
GOLDEN = {
    ("a", 1, "paper-mc", 0): "9da32d10614df48682cba9c5a81ae10320a1b9a636dacb71f3fcfcbb3f964682",
    ("b", 1, "bounded", 1): "38ed87664e0b67ef48c25ac9a3d4b4b4b518203624f8de267e10d577019732a2",
    ("a", 3, "paper-mc", 2): "70b603c2f36d81e5e9eda6ed0cf0e2d09dbc7f15efbb331810c923867cd747e4",
}


def _golden_run(key):
    point, n, noise, seed = key
    commands = [_command(c, k, n) for k, c in enumerate(_commands(seed=seed))]
    return _world_run(POINT_A if point == "a" else POINT_B, n, noise, seed, 0.05, GUST,
                      np.broadcast_to(X0[0], (n, 5)), commands)


@pytest.mark.parametrize("key", list(GOLDEN), ids=lambda k: "-".join(map(str, k)))
def test_world_matches_the_numbers_recorded_before_the_float_path(key, monkeypatch):
    monkeypatch.setattr(sim_bridge.plant, "zoh", make_pinned_zoh())
    world, frames = _golden_run(key)
    pinned = load_pinned()[key[0]]
    assert _same(world.plant.Ad, pinned["Ad"]) and _same(world.plant.Bd, pinned["Bd"])  # the pin took
    assert _digest(frames, world.log.arrays()) == GOLDEN[key]


# Spread of Ad and Bd between OpenBLAS kernels, measured on an AVX-512 Xeon with
# OPENBLAS_CORETYPE unset (SkylakeX), Prescott, Nehalem, Sandybridge and Haswell: four
# different results, at most 0.74 eps * max|entry| apart (the largest, point b's Bd). A
# stale or mistyped fixture would be off by far more than rounding; 100 eps * max|entry|
# is two orders above the measured spread, so no kernel trips it.
ZOH_KERNEL_TOL_EPS = 100.0


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_pinned_matrices_are_this_machines_zoh_up_to_kernel_rounding(point):
    pinned = load_pinned()[point.id]
    plant = Plant(point, 1.0 / SERVO_RATE_HZ)
    assert _same(plant.Ac, pinned["A"]) and _same(plant.Bc, pinned["B"]) and plant.dt_s == pinned["dt_s"]
    eps = np.finfo(np.float64).eps
    for name in ("Ad", "Bd"):
        here, pin = getattr(plant, name), pinned[name]
        assert np.max(np.abs(here - pin)) <= ZOH_KERNEL_TOL_EPS * eps * np.max(np.abs(pin)), name
