"""Delilah linear models: published points a and b, and the reconstructed 42-point grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import units
from autopilot.core.air_data import dynamic_pressure_pa
from autopilot.core.atmosphere import isa
from sim_bridge import envelope
from sim_bridge.envelope import (
    ENVELOPE_MACH,
    ENVELOPE_P_PSF,
    GRID_ALTITUDES_FT,
    GRID_MACHS,
    POINT_A,
    POINT_B,
    get_point,
    grid_points,
    synthesise,
)

# The modes are LAPACK eigenvalues: CI runs this module again under a second BLAS kernel (.ci/run).
pytestmark = pytest.mark.float_sensitive

# Golden copies of the matrices in shared/spec/paper-digest.md section 2, typed in again
# here (not imported) so a slip in the module cannot hide behind itself.
DIGEST_G_A = [
    [-0.01213, 0.05233, -0.00007, -31.91731, -54.2126],
    [-0.07226, -0.70408, 0.001, -4.02416, 433.03],
    [0.12422, -0.99225, 0, 437.387, 0],
    [0, 0, 0, 0, 1],
    [0.00615, -0.03901, 0, 0.00001, -0.596],
]
DIGEST_H_A = [2.062, 46.2402, 0, 0, 23.275]
DIGEST_G_B = [
    [-0.21389, 0.0076, 0.00024, -32.17644, -9.83138],
    [-0.45528, -1.80203, 0.00273, -0.41842, 903.7794],
    [0.01088, -1.0, 0, 929.14, 0],
    [0, 0, 0, 0, 1],
    [0.03835, -0.1119, 0.0001, 0.58069, -1.818247],
]
DIGEST_H_B = [25.97, 230.3706, 0, 0, 136.15]


def _p_psf(altitude_ft: float, mach: float) -> float:
    return units.pa_to_psf(dynamic_pressure_pa(isa(units.ft_to_m(altitude_ft)).pressure_pa, mach))


def test_point_a_holds_the_digest_matrices_and_condition():
    assert np.array_equal(POINT_A.G, np.array(DIGEST_G_A, dtype=float))
    assert np.array_equal(POINT_A.H, np.array(DIGEST_H_A, dtype=float))
    assert (POINT_A.id, POINT_A.altitude_ft, POINT_A.p_psf, POINT_A.mach) == ("a", 4376, 200, 0.40)
    assert POINT_A.reconstructed is False


def test_point_b_holds_the_digest_matrices_and_condition():
    assert np.array_equal(POINT_B.G, np.array(DIGEST_G_B, dtype=float))
    assert np.array_equal(POINT_B.H, np.array(DIGEST_H_B, dtype=float))
    assert (POINT_B.id, POINT_B.altitude_ft, POINT_B.p_psf, POINT_B.mach) == ("b", 4464, 900, 0.85)
    assert POINT_B.reconstructed is False


def _short_period(point):
    ev = point.eigenvalues  # sorted by decreasing modulus: the short-period pair first
    return ev[0] if ev[0].imag > 0 else ev[1]


def test_point_a_short_period_matches_the_digest():
    # Digest: "point a short period about -0.64 +/- 4.15j"; 0.01 covers its 2-digit rounding.
    sp = _short_period(POINT_A)
    assert sp.real == pytest.approx(-0.64, abs=0.01)
    assert sp.imag == pytest.approx(4.15, abs=0.01)


def test_point_b_short_period_matches_the_digest():
    # Digest: "point b about -1.81 +/- 10.04j".
    sp = _short_period(POINT_B)
    assert sp.real == pytest.approx(-1.81, abs=0.01)
    assert sp.imag == pytest.approx(10.04, abs=0.01)


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_published_points_are_open_loop_stable(point):
    # The paper: "all open-loop stable". The slow height mode is the closest to 0 (~ -4e-4).
    assert np.all(point.eigenvalues.real < 0)


def test_theta_trim_at_a_is_asin_g31():
    # Digest: trim pitch = asin(g31), g31 = 0.12422 at point a.
    assert POINT_A.theta_trim_rad == math.asin(0.12422)


def test_airspeed_is_isa_true_airspeed():
    # 0.4 x ISA speed of sound at 4376 ft (1334 m); the printed g34 = 437.387 is 0.55 % lower.
    a_m_s = isa(units.ft_to_m(4376.0)).speed_of_sound_m_s
    assert POINT_A.airspeed_ft_s == pytest.approx(0.4 * a_m_s / units.FT_M, rel=1e-15)
    assert POINT_A.G[2, 3] / POINT_A.airspeed_ft_s == pytest.approx(0.9945, abs=1e-3)


def test_point_arrays_are_read_only():
    with pytest.raises(ValueError):
        POINT_A.G[0, 0] = 1.0
    with pytest.raises(ValueError):
        POINT_B.H[0] = 1.0


def test_flight_point_copies_its_input_arrays():
    g = np.array(DIGEST_G_A, dtype=float)
    pt = envelope.FlightPoint("x", 0.0, 0.4, 200.0, g, np.array(DIGEST_H_A, float), True)
    g[0, 0] = 99.0  # the caller's array stays writable and the point is unaffected
    assert pt.G[0, 0] == -0.01213


def test_flight_point_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="5x5"):
        envelope.FlightPoint("x", 0.0, 0.4, 200.0, np.zeros((4, 4)), np.zeros(5), True)


def test_synthesis_at_point_a_condition_reproduces_a_exactly():
    pt = synthesise(4376.0, 0.40)
    assert np.array_equal(pt.G, POINT_A.G)
    assert np.array_equal(pt.H, POINT_A.H)
    assert pt.reconstructed is True


def test_synthesis_at_point_b_condition_reproduces_b_exactly():
    pt = synthesise(4464.0, 0.85)
    assert np.array_equal(pt.G, POINT_B.G)
    assert np.array_equal(pt.H, POINT_B.H)


def test_synthesised_p_is_the_isa_value_not_the_papers_rounded_one():
    # 0.7 P_s M^2 at 4376 ft, M 0.4 is 201.86 psf; the paper quotes "200".
    pt = synthesise(4376.0, 0.40)
    assert pt.p_psf == pytest.approx(201.858, abs=1e-3)


def test_control_derivatives_scale_with_dynamic_pressure_at_fixed_mach():
    # At one Mach the coefficient is the same, so H is proportional to p (up to rounding).
    lo, hi = synthesise(0.0, 0.6), synthesise(18000.0, 0.6)
    np.testing.assert_allclose(hi.H / hi.p_psf, lo.H / lo.p_psf, rtol=1e-12)


def test_velocity_derivatives_scale_with_rho_v_at_fixed_mach():
    lo, hi = synthesise(0.0, 0.6), synthesise(18000.0, 0.6)
    rho_v = [isa(units.ft_to_m(p.altitude_ft)).density_kg_m3 * p.airspeed_ft_s for p in (lo, hi)]
    for ij in [(0, 0), (0, 1), (1, 0), (1, 1), (4, 0), (4, 1), (4, 4)]:
        assert hi.G[ij] / lo.G[ij] == pytest.approx(rho_v[1] / rho_v[0], rel=1e-12), ij


def test_trim_pitch_scales_with_inverse_dynamic_pressure_at_fixed_mach():
    lo, hi = synthesise(0.0, 0.6), synthesise(18000.0, 0.6)
    # theta0 * p is the Mach coefficient; asin(g31) recovers theta0 to within rounding.
    assert hi.theta_trim_rad * hi.p_psf == pytest.approx(lo.theta_trim_rad * lo.p_psf, rel=1e-9)


def test_kinematic_row_is_rebuilt_from_trim_pitch_and_airspeed():
    # h-dot row [sin th0, -cos th0, 0, V, 0]; g32 and g34 carry the anchors' printed offsets
    # (|cos| of a printed 0.99225 vs exact 0.992255; V 0.55 % below ISA), so 1e-2 relative.
    pt = synthesise(12000.0, 0.70)
    th0 = pt.theta_trim_rad
    np.testing.assert_allclose(
        pt.G[2], [math.sin(th0), -math.cos(th0), 0.0, pt.airspeed_ft_s, 0.0], rtol=1e-2
    )
    assert pt.G[3].tolist() == [0.0, 0.0, 0.0, 0.0, 1.0]


def test_mach_coefficients_are_clamped_outside_the_envelope():
    # Above M 0.85 the coefficients are b's; the control column still grows with p.
    at, beyond = synthesise(10000.0, 0.85), synthesise(10000.0, 0.90)
    np.testing.assert_allclose(beyond.H / beyond.p_psf, at.H / at.p_psf, rtol=1e-12)


def test_synthesise_rejects_conditions_outside_its_range():
    with pytest.raises(ValueError, match="mach"):
        synthesise(0.0, 1.2)
    with pytest.raises(ValueError, match="altitude_ft"):
        synthesise(40000.0, 0.6)


def test_grid_has_42_points_with_unique_ids():
    pts = grid_points()
    assert len(pts) == 42  # the paper's count, reproduced by the digest's grid rule
    ids = [p.id for p in pts]
    assert len(set(ids)) == 42
    assert {"h00-m40", "h06-m45", "h30-m85"} <= set(ids)


def test_grid_is_the_digest_mach_altitude_grid():
    assert GRID_ALTITUDES_FT == (0, 6000, 12000, 18000, 24000, 30000)
    assert tuple(round(0.40 + 0.05 * k, 2) for k in range(10)) == GRID_MACHS
    assert (ENVELOPE_P_PSF, ENVELOPE_MACH) == ((200.0, 900.0), (0.40, 0.85))
    kept = {
        envelope.grid_id(h, m)
        for h in GRID_ALTITUDES_FT
        for m in GRID_MACHS
        if 200.0 <= _p_psf(h, m) <= 900.0
    }
    assert kept == {p.id for p in grid_points()}


def test_grid_points_lie_in_the_dynamic_pressure_envelope():
    for p in grid_points():
        assert 200.0 <= p.p_psf <= 900.0, p.id
        assert p.p_psf == _p_psf(p.altitude_ft, p.mach)
        assert p.reconstructed is True


def test_every_grid_point_is_open_loop_stable():
    # The paper: "All 42 are open-loop stable". Largest real part found: about -5e-4 1/s.
    worst = max(p.eigenvalues.real.max() for p in grid_points())
    assert worst < 0.0


def test_grid_short_period_stays_between_a_and_b_like_values():
    # Sanity of the synthesis: every short period is damped and oscillatory, with a
    # frequency in the range spanned by a (4.15 rad/s) and b (10.04) give or take 10 %.
    for p in grid_points():
        sp = _short_period(p)
        assert sp.real < 0 and 0.9 * 4.15 < sp.imag < 1.1 * 10.04, p.id


def test_grid_points_are_cached():
    assert grid_points() is grid_points()


def test_get_point_finds_published_and_grid_points_case_insensitively():
    assert get_point("a") is POINT_A
    assert get_point("B") is POINT_B
    assert get_point("H06-M45") is get_point("h06-m45")
    assert get_point("h06-m45").altitude_ft == 6000 and get_point("h06-m45").mach == 0.45


def test_get_point_error_lists_the_valid_ids():
    with pytest.raises(ValueError) as err:
        get_point("h99-m99")
    msg = str(err.value)
    assert "h99-m99" in msg
    for pid in ("a", "b", "h00-m40", "h30-m85"):
        assert pid in msg
