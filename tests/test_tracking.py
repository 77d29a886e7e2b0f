"""Ground tracking: the stations and the Earth's rotation (against ERFA's own values), visibility
and the Moon's occultation on hand-computed cases, the world's variational equations against
finite differences, the filter's consistency, GatewayNRHO-v1 and bad settings."""

import math
import warnings

import numpy as np
import pytest

erfa = pytest.importorskip("erfa")
pytest.importorskip("jplephem")

from lunar_gym import tracking  # noqa: E402
from lunar_gym.core import groundtrack, nbody  # noqa: E402
from lunar_gym.validation import ParameterError  # noqa: E402

EPOCHS = ("2027-01-01", "2027-07-01T06:00:00")


def _jd(epoch):
    from lunar_gym.ephemeris import julian_date

    return julian_date(epoch)


@pytest.mark.parametrize("epoch", EPOCHS)
def test_the_earths_rotation_is_erfas_at_two_epochs(epoch):
    """The GCRS-to-ITRS matrix is ERFA's c2t06a at the UT1 and TT ERFA's own time-scale routines
    give for the TDB epoch, the composition of its parts (the CIO-based precession-nutation and
    the Earth rotation angle, erfa.era00), and it comes back to itself after a sidereal day."""
    jd = _jd(epoch)
    mat = tracking.celestial_to_terrestrial(jd)[0]
    d1, d2 = math.floor(jd), jd - math.floor(jd)
    tt1, tt2 = erfa.tdbtt(d1, d2, erfa.dtdb(d1, d2, 0.0, 0.0, 0.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", erfa.ErfaWarning)
        u1, u2 = erfa.utcut1(*erfa.taiutc(*erfa.tttai(tt1, tt2)), 0.0)
    assert np.allclose(mat, erfa.c2t06a(tt1, tt2, u1, u2, 0.0, 0.0), rtol=0, atol=1e-15)
    # UT1 = UTC = TT - 69.184 s (37 leap seconds, the last of 2017)
    assert (tt1 - u1) + (tt2 - u2) == pytest.approx(69.184 / 86400, abs=2e-8)
    # the same matrix composed from its parts: the CIO-based celestial-to-intermediate matrix
    # and the Earth rotation angle (erfa.era00), no polar motion
    era = erfa.era00(u1, u2)
    assert np.allclose(mat, erfa.c2tcio(erfa.c2i06a(tt1, tt2), era, np.eye(3)), atol=1e-15)
    # the ITRS x axis, in the intermediate frame, lies at the Earth rotation angle from the CIO
    x = erfa.c2i06a(tt1, tt2) @ (mat.T @ [1.0, 0.0, 0.0])
    assert (
        abs((math.atan2(x[1], x[0]) - era + math.pi) % (2 * math.pi) - math.pi) < 1e-9
    )  # (s': 6e-11)
    sidereal = 86164.0905 / 86400
    later = tracking.celestial_to_terrestrial(jd + sidereal)[0]
    assert np.allclose(later, mat, atol=2e-5)  # a turn on (precession-nutation: 1e-5 a day)


@pytest.mark.parametrize("epoch", EPOCHS)
@pytest.mark.parametrize("name", sorted(tracking.STATIONS))
def test_a_stations_state_is_its_itrs_position_turned_by_erfa(name, epoch):
    """At two epochs the station's GCRS position is ERFA's matrix applied to its ITRS position
    (its geodetic coordinates ERFA's gc2gd, the published latitude and longitude to 0.001 deg),
    and its velocity is the Earth's rotation, omega x r, to 1 mm/s."""
    jd = _jd(epoch)
    state, up = tracking.station_states(name, jd)
    xyz, up_itrs = tracking.station_itrs(name)
    mat = tracking.celestial_to_terrestrial(jd)[0]
    assert np.allclose(state[0, :3], mat.T @ xyz, rtol=0, atol=1e-6)
    assert np.allclose(up[0], mat.T @ up_itrs, atol=1e-12)
    lon, lat, height = erfa.gc2gd(1, xyz)
    published = {"DSS-14": (35.4259, 243.1105), "DSS-43": (-35.4024, 148.9813),
                 "DSS-63": (40.4313, 355.7520)}  # fmt: skip
    assert math.degrees(lat) == pytest.approx(published[name][0], abs=1e-3)
    assert math.degrees(lon) % 360 == pytest.approx(published[name][1], abs=1e-3)
    assert 600 < height < 1100  # m above WGS84
    omega = 7.292115e-5  # rad/s, the Earth's rotation rate, about the pole of date (ITRS z)
    spin = np.cross(omega * (mat.T @ [0.0, 0.0, 1.0]), state[0, :3])
    assert np.allclose(state[0, 3:], spin, rtol=0, atol=1e-3)


def test_visibility_and_the_moons_occultation_on_hand_cases():
    """The Moon at the origin, radius 1; a station at (-100, 0, 0) looking up along +x or +z."""
    R = 1.0
    up_x, up_z = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)

    def seen(x, up=up_x, mask_deg=10.0):
        return groundtrack.visible(-100.0, 0.0, 0.0, *up, *x, math.sin(math.radians(mask_deg)), R)

    assert not seen((5.0, 0.0, 0.0))  # straight behind the Moon
    assert seen((-50.0, 0.0, 0.0))  # in front of it
    # past the limb: the line from the station to (5, y, 0) passes the centre at
    # |S x X| / |X - S| = 100 y / sqrt(105^2 + y^2): y = 2 gives 1.904 (seen); by hand, y = 1.06
    # gives 1.00947 (seen) and y = 1.04 gives 0.99043 (hidden)
    assert seen((5.0, 2.0, 0.0))
    assert seen((5.0, 1.06, 0.0)) and not seen((5.0, 1.04, 0.0))
    # elevation from the local vertical +z: a target at 5 deg is below a 10 deg mask, at 15 above
    for elev, want in ((5.0, False), (15.0, True)):
        e = math.radians(elev)
        target = (-100.0 + 50 * math.cos(e), 0.0, 50 * math.sin(e))
        assert seen(target, up_z) is want


def test_range_and_range_rate_by_hand():
    x = np.array([3.0, 4.0, 0.0, 1.0, 0.0, 0.0])
    s = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    rho, rate = groundtrack.range_and_rate(x, s)
    assert rho == 5.0 and rate == pytest.approx((3 * 1 + 4 * -1) / 5.0)


@pytest.fixture(scope="module")
def world():
    from lunar_gym.catalogue import load_family
    from lunar_gym.ephemeris import reference_world
    from lunar_gym.perturbations import SolarRadiationPressure, make_disturbance
    from lunar_gym.system import CR3BPSystem

    s = CR3BPSystem.earth_moon()
    m = load_family("L2_nrho_south", s)
    chi = s.from_km(0.5 * (3143.0 + 3145.2))
    state = m.evaluate(np.array([chi]), np.array([0.0]))[0]
    srp = next(c for c in make_disturbance("srp").components
               if isinstance(c, SolarRadiationPressure))  # fmt: skip
    return s, reference_world("2027-01-01", state, float(m.period(chi)), 56.0, 1, True, s, srp)


def test_the_world_stm_is_the_finite_difference_of_its_flow(world):
    """Over a revolution of the 9:2 NRHO (through its perilune) the transition matrix of
    propagate_variational matches central differences of the truth's propagation to 1e-7
    (relative), and its state is the truth's propagation exactly (the same steps)."""
    s, w = world
    e = w.ephemeris
    x = e.to_inertial(0.0, w.baseline.sample([0.0])[0])
    t0, dt = e.step_tu, w.period
    out, phi, q = np.empty(6), np.empty((6, 6)), np.empty((6, 6))
    assert nbody.propagate_variational(x, t0, dt, e.eph, 0.0, 1e-12, out, phi, q) > 0
    ref = np.empty(6)
    nbody.propagate(x, t0, dt, e.eph, np.empty((0, 3)), 1e-12, ref)
    assert np.array_equal(out, ref)
    fd = np.zeros((6, 6))
    for j in range(6):
        hi, lo = x.copy(), x.copy()
        hi[j] += 1e-7
        lo[j] -= 1e-7
        a, b = np.empty(6), np.empty(6)
        nbody.propagate(hi, t0, dt, e.eph, np.empty((0, 3)), 1e-13, a)
        nbody.propagate(lo, t0, dt, e.eph, np.empty((0, 3)), 1e-13, b)
        fd[:, j] = (a - b) / 2e-7
    assert np.abs(phi - fd).max() < 1e-7 * np.abs(fd).max()
    # the process noise's covariance: symmetric, positive, q dt on the velocity's trace at first
    nbody.propagate_variational(x, t0, 1e-3, e.eph, 1e-6, 1e-12, out, phi, q)
    assert np.allclose(q, q.T) and np.linalg.eigvalsh(q).min() > 0
    assert np.trace(q[3:, 3:]) == pytest.approx(3 * 1e-6 * 1e-3, rel=1e-3)


def _nees_runs(world, runs, revs):
    s, w = world
    e = w.ephemeris
    g = tracking.DSN
    table = tracking.measurement_table(g, w, s, w.schedule[revs])
    p = g.parameters(s, e.step_tu)[0]
    sig = g.prior(s)
    L, y, out = np.empty((6, 6)), np.empty(6), np.empty(6)
    nees = np.empty((runs, revs))
    used = 0
    for run in range(runs):
        rng = np.random.default_rng(run)
        x = e.to_inertial(0.0, w.baseline.sample([0.0])[0])
        f = np.zeros(1, dtype=groundtrack.FILTER)
        f["x"][0] = x + sig * rng.standard_normal(6)
        f["P"][0] = np.diag(sig**2)
        for k in range(revs):
            steps, n, ok = groundtrack.track_interval(x, w.schedule[k], w.schedule[k + 1], e.eph,
                                                      e.eph, table, p, f[0], rng, out)  # fmt: skip
            assert steps > 0 and ok
            used += n
            x = out.copy()
            nees[run, k] = groundtrack.nees(f[0], x, L, y)
    return nees, used


def test_the_tracking_filter_is_consistent_over_50_runs(world):
    """50 runs of three revolutions of the 9:2 NRHO's baseline in the ephemeris world (the
    truth with the unmodelled acceleration the filter's process noise describes), the DSN
    schedule and noises, the 12-hour cut-off: the NEES at each decision, averaged over the runs,
    lies in the two-sided 99% chi-square band of 50 runs x 6 states (the mean of all three in
    the 95% band)."""
    from scipy.stats import chi2

    nees, used = _nees_runs(world, 50, 3)
    lo, hi = chi2.ppf([0.005, 0.995], 50 * 6) / 50
    assert np.all((lo < nees.mean(0)) & (nees.mean(0) < hi)), nees.mean(0)
    lo, hi = chi2.ppf([0.025, 0.975], 150 * 6) / 150
    assert lo < nees.mean() < hi
    assert used > 50 * 3 * 200  # about 280 measurements per revolution are seen


@pytest.mark.slow
def test_the_tracking_filter_is_consistent_over_50_runs_of_twelve_revolutions(world):
    from scipy.stats import chi2

    nees, _ = _nees_runs(world, 50, 12)
    lo, hi = chi2.ppf([0.025, 0.975], 600 * 6) / 600
    assert lo < nees.mean() < hi
    lo, hi = chi2.ppf([0.0005, 0.9995], 50 * 6) / 50
    assert np.all((lo < nees.mean(0)) & (nees.mean(0) < hi)), nees.mean(0)


@pytest.mark.parametrize(
    "settings, match",
    [
        ({"stations": ()}, "no station"),
        ({"stations": ("DSS-99",)}, "DSS-14"),
        ({"range_sigma_m": -1.0}, "range_sigma_m"),
        ({"range_rate_sigma_mmps": 0.0}, "range_rate_sigma_mmps"),
        ({"process_psd_m2s3": -1e-15}, "process_psd_m2s3"),
        ({"passes_per_day": 4, "pass_hours": 8.0}, "24 hours"),
        ({"cutoff_hours": -1.0}, "cutoff_hours"),
        ({"elevation_mask": 5.0}, "elevation_mask_deg"),
    ],
)
def test_bad_tracking_settings_fail_clearly(settings, match):
    with pytest.raises(ParameterError, match=match):
        tracking.tracking_settings(settings)


def test_bad_tracking_settings_of_the_env_fail_clearly():
    import gymnasium as gym

    import lunar_gym  # noqa: F401

    with pytest.raises(ParameterError, match="shorter than the decision interval"):
        gym.make("lunar_gym/GatewayNRHO-v1", revolutions=1.0, tracking={"cutoff_hours": 200.0})
    with pytest.raises(ParameterError, match="tracking"):
        gym.make("lunar_gym/GatewayNRHO-v1", od_position_sigma_km=1.0)
    with pytest.raises(ParameterError, match="reference='baseline'"):
        gym.make("lunar_gym/L2NRHO-v0", tracking="dsn", navigation=False)
    with pytest.raises(ParameterError, match="tracking"):
        gym.make("lunar_gym/GatewayNRHO-v1", tracking="radar")


def test_the_decisions_phase_moves_the_maneuvers_along_the_orbit():
    """decision_phase=0.5 puts the one-per-revolution decisions at perilune: the first after a
    revolution and a half of the frame's time, the next a revolution later; out of [0, 1) it
    fails."""
    import gymnasium as gym

    import lunar_gym  # noqa: F401

    env = gym.make("lunar_gym/GatewayNRHO-v1", revolutions=3.0, decision_phase=0.5)
    w = env.unwrapped.world
    tau = w.ephemeris.frame_time(w.schedule[:3]) / w.period
    assert np.allclose(tau, [0.0, 1.5, 2.5], atol=1e-9)
    with pytest.raises(ParameterError, match="decision_phase"):
        gym.make("lunar_gym/GatewayNRHO-v1", revolutions=3.0, decision_phase=1.5)
