"""ISA atmosphere, air-data relations and unit conversions against table values and identities."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import units
from autopilot.core.air_data import (
    compute_air_data,
    dynamic_pressure_pa,
    equivalent_airspeed_m_s,
    impact_pressure_pa,
    mach_from_pressures,
    true_airspeed_m_s,
)
from autopilot.core.atmosphere import (
    R_AIR_J_KG_K,
    isa,
    speed_of_sound_m_s,
    static_pressure_pa,
    temperature_k,
)

# (altitude m, T K, p Pa, rho kg/m3, a m/s) from the ICAO standard atmosphere table (Doc 7488).
ISA_TABLE = [
    (0.0, 288.15, 101325.0, 1.2250, 340.29),
    (3048.0, 268.34, 69682.0, 0.90464, 328.39),  # 10,000 ft
    (11000.0, 216.65, 22632.0, 0.36392, 295.07),  # tropopause
    (20000.0, 216.65, 5474.9, 0.088035, 295.07),  # top of the isothermal layer
]


@pytest.mark.parametrize(("h_m", "t_k", "p_pa", "rho", "a_m_s"), ISA_TABLE)
def test_isa_matches_standard_table(h_m, t_k, p_pa, rho, a_m_s):
    s = isa(h_m)
    # Table values are printed to 5 significant figures: compare to half a unit in the last place.
    assert s.temperature_k == pytest.approx(t_k, abs=0.005)
    assert s.pressure_pa == pytest.approx(p_pa, rel=2e-5)
    assert s.density_kg_m3 == pytest.approx(rho, rel=1e-4)
    assert s.speed_of_sound_m_s == pytest.approx(a_m_s, abs=0.005)


def test_isa_sea_level_is_exactly_the_defining_constants():
    s = isa(0.0)
    assert s.temperature_k == 288.15
    assert s.pressure_pa == 101325.0
    # rho0 = p0 / (R T0) = 101325 / (287.05287 * 288.15) = 1.2250 kg/m3
    assert s.density_kg_m3 == pytest.approx(101325.0 / (287.05287 * 288.15), rel=1e-15)


def test_isa_is_continuous_at_the_tropopause():
    below, above = isa(11000.0 - 1e-6), isa(11000.0 + 1e-6)
    assert below.pressure_pa == pytest.approx(above.pressure_pa, rel=1e-9)
    assert below.temperature_k == pytest.approx(above.temperature_k, abs=1e-8)


def test_isa_state_obeys_the_gas_law():
    s = isa(1333.8)  # point a, 4376 ft
    assert s.pressure_pa == pytest.approx(s.density_kg_m3 * R_AIR_J_KG_K * s.temperature_k, rel=1e-15)


def test_float_and_array_atmosphere_paths_are_bit_identical():
    h = np.array([-1000.0, 0.0, 1333.8, 3048.0, 10999.0, 11000.0, 11001.0, 15000.0, 20000.0])
    t_arr, p_arr = temperature_k(h), static_pressure_pa(h)
    a_arr = speed_of_sound_m_s(t_arr)
    for i, hi in enumerate(h):
        hf = float(hi)
        assert temperature_k(hf) == t_arr[i]
        assert static_pressure_pa(hf) == p_arr[i]
        assert speed_of_sound_m_s(temperature_k(hf)) == a_arr[i]
        assert isa(hf).pressure_pa == p_arr[i]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -1000.1, 20000.1, 1e9])
def test_isa_rejects_nan_and_out_of_range_altitude_naming_altitude_m(bad):
    with pytest.raises(ValueError, match="altitude_m") as exc:
        isa(bad)
    assert "[-1000, 20000]" in str(exc.value)


@pytest.mark.parametrize("mach", [0.05, 0.2, 0.4, 0.6, 0.85, 0.99])
@pytest.mark.parametrize("h_m", [0.0, 1333.8, 9144.0])
def test_mach_round_trips_through_impact_pressure(mach, h_m):
    ps = isa(h_m).pressure_pa
    qc = impact_pressure_pa(ps, mach)
    assert mach_from_pressures(ps, qc) == pytest.approx(mach, rel=1e-13)


def test_impact_pressure_at_mach_0_5_sea_level_hand_value():
    # q_c/P_s = (1 + 0.2*0.25)^3.5 - 1 = 1.05^3.5 - 1 = 0.186212...
    assert impact_pressure_pa(101325.0, 0.5) == pytest.approx(101325.0 * (1.05**3.5 - 1.0), rel=1e-14)
    ratio = impact_pressure_pa(1.0, 0.5)
    assert ratio == pytest.approx(0.186212, abs=1e-6)


def test_mach_round_trip_on_arrays_matches_float_path_bitwise():
    ps = np.array([101325.0, 86294.8, 30000.0])
    m = np.array([0.4, 0.62, 0.85])
    qc = impact_pressure_pa(ps, m)
    back = mach_from_pressures(ps, qc)
    for i in range(3):
        assert impact_pressure_pa(float(ps[i]), float(m[i])) == qc[i]
        assert mach_from_pressures(float(ps[i]), float(qc[i])) == back[i]
    np.testing.assert_allclose(back, m, rtol=1e-13)


@pytest.mark.parametrize(("h_m", "mach"), [(0.0, 0.4), (1333.8, 0.4), (1360.6, 0.85), (9144.0, 0.6)])
def test_dynamic_pressure_0p7_ps_m2_equals_half_rho_v_squared(h_m, mach):
    # 0.5 rho V^2 = 0.5 (P/RT) M^2 gamma R T = (gamma/2) P M^2 = 0.7 P M^2: an identity.
    s = isa(h_m)
    v = true_airspeed_m_s(mach, s.temperature_k)
    assert dynamic_pressure_pa(s.pressure_pa, mach) == pytest.approx(0.5 * s.density_kg_m3 * v * v, rel=1e-13)
    assert dynamic_pressure_pa(s.pressure_pa, mach) == pytest.approx(0.7 * s.pressure_pa * mach**2, rel=1e-15)


def test_point_a_condition_gives_about_200_psf():
    # Paper point a: 4376 ft, M 0.4, p = 200 psf. ISA gives P_s = 86295 Pa there, so
    # p = 0.7 * 86295 * 0.16 = 9665 Pa = 201.9 psf: within 1 % of the printed 200 psf.
    ps = isa(units.ft_to_m(4376.0)).pressure_pa
    assert ps == pytest.approx(86295.0, abs=1.0)
    assert units.pa_to_psf(dynamic_pressure_pa(ps, 0.4)) == pytest.approx(200.0, rel=0.01)


def test_compute_air_data_from_hpa_inputs_at_sea_level_mach_half():
    ps = 101325.0
    qc_hpa = impact_pressure_pa(ps, 0.5) / 100.0
    air = compute_air_data(1013.25, qc_hpa, 288.15)
    assert air.mach == pytest.approx(0.5, rel=1e-13)
    assert air.static_pa == pytest.approx(101325.0, rel=1e-15)
    # p = 0.7 * 101325 * 0.25 = 17731.875 Pa = 370.34 psf
    assert air.p_psf == pytest.approx(17731.875 / 47.880259, rel=1e-7)
    assert air.p_psf == pytest.approx(370.34, abs=0.01)
    # V = 0.5 * 340.294 m/s
    assert air.true_airspeed_m_s == pytest.approx(170.147, abs=1e-3)


def _isa_air_data(h_m, mach):
    """compute_air_data fed the ISA static pressure, impact pressure and temperature at (h_m, mach)."""
    s = isa(h_m)
    return s, compute_air_data(s.pressure_pa / 100.0, impact_pressure_pa(s.pressure_pa, mach) / 100.0, s.temperature_k)


@pytest.mark.parametrize("mach", [0.4, 0.6, 0.75])
def test_equivalent_airspeed_equals_true_airspeed_at_isa_sea_level(mach):
    # rho = rho0 at sea level, so sqrt(2 p / rho0) = sqrt(rho0 V^2 / rho0) = V.
    # M 0.6: V = 0.6 * 340.294 = 204.18 m/s (the PID's PID_REF_EAS default, 204.2).
    _, air = _isa_air_data(0.0, mach)
    assert air.equivalent_airspeed_m_s == pytest.approx(air.true_airspeed_m_s, rel=1e-12)
    assert air.equivalent_airspeed_m_s == pytest.approx(mach * 340.294, abs=1e-3)


def test_equivalent_airspeed_at_24000_ft_is_tas_times_sqrt_density_ratio():
    # 24000 ft = 7315.2 m: T = 288.15 - 0.0065 * 7315.2 = 240.60 K, P = 39271 Pa,
    # rho = 39271 / (287.053 * 240.60) = 0.56861 kg/m3, rho/rho0 = 0.56861 / 1.2250 = 0.46417,
    # sqrt = 0.68130. M 0.6: TAS = 0.6 * 310.95 = 186.57 m/s, EAS = 186.57 * 0.68130 = 127.11 m/s;
    # also p = 0.7 * 39271 * 0.36 = 9896.3 Pa and sqrt(2 * 9896.3 / 1.2250) = 127.11 m/s.
    s, air = _isa_air_data(7315.2, 0.6)
    sigma = s.density_kg_m3 / isa(0.0).density_kg_m3
    assert sigma == pytest.approx(0.46417, abs=1e-5)
    assert air.true_airspeed_m_s == pytest.approx(186.57, abs=0.01)
    assert air.equivalent_airspeed_m_s == pytest.approx(air.true_airspeed_m_s * math.sqrt(sigma), rel=1e-12)
    assert air.equivalent_airspeed_m_s == pytest.approx(127.11, abs=0.01)


def test_equivalent_airspeed_float_and_array_paths_are_bit_identical():
    p = np.array([0.0, 9896.286467923845, 25532.0, 43000.0])
    eas = equivalent_airspeed_m_s(p)
    for i, pi in enumerate(p):
        assert equivalent_airspeed_m_s(float(pi)) == eas[i]


def test_unit_conversions_match_definitions():
    assert units.psf_to_pa(1.0) == pytest.approx(47.880, abs=5e-4)  # 1 lbf/ft2 = 4.44822 N / 0.092903 m2
    assert units.psf_to_pa(1.0) == pytest.approx(47.88025898, rel=1e-9)
    assert units.ft_to_m(1.0) == 0.3048  # exact by definition
    assert units.m_to_ft(0.3048) == 1.0
    assert units.ft_to_m(10000.0) == pytest.approx(3048.0, rel=1e-15)
    assert units.ft_s_to_m_s(1.0) == 0.3048
    assert units.hpa_to_pa(1013.25) == 101325.0
    assert units.pa_to_hpa(101325.0) == 1013.25
    assert units.psf_to_hpa(1.0) == pytest.approx(0.4788025898, rel=1e-9)
    assert units.hpa_to_psf(units.psf_to_hpa(200.0)) == pytest.approx(200.0, rel=1e-15)
    assert units.k_to_cdegc(288.15) == pytest.approx(1500.0, abs=1e-9)
    assert units.cdegc_to_k(1500.0) == pytest.approx(288.15, abs=1e-12)
    assert units.deg_to_rad(180.0) == math.pi
    assert units.rad_to_deg(math.pi) == 180.0
    assert units.m_s_to_ft_s(units.G0_M_S2) == pytest.approx(32.174, abs=5e-4)  # 9.80665 / 0.3048
    assert units.m_s_to_ft_s(units.G0_M_S2) == units.G0_FT_S2


def test_unit_conversions_work_on_arrays():
    x = np.array([1.0, 200.0, 900.0])
    np.testing.assert_array_equal(units.psf_to_pa(x), np.array([units.psf_to_pa(float(v)) for v in x]))
    np.testing.assert_allclose(units.m_to_ft(units.ft_to_m(x)), x, rtol=1e-15)  # 1 ulp of round-off
