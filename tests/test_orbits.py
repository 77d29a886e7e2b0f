"""Periodic orbits and the shipped catalogue, against the JPL catalogue and first principles."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import lunar_gym
from lunar_gym import CR3BPSystem, catalogue, dynamics
from lunar_gym.cli import main as cli
from lunar_gym.family_model import nu_angle
from lunar_gym.orbits import families as fam
from lunar_gym.orbits.correction import SymmetricOrbitProblem, newton

NAMES = fam.family_names()


@pytest.fixture(scope="module")
def models():
    return {name: lunar_gym.load_family(name) for name in NAMES}


def test_catalogue_lists_every_family():
    assert lunar_gym.families() == NAMES
    assert set(NAMES) == {
        "L1_lyapunov",
        "L2_lyapunov",
        "L1_halo_north",
        "L1_halo_south",
        "L2_halo_north",
        "L2_halo_south",
        "L1_nrho_north",
        "L1_nrho_south",
        "L2_nrho_north",
        "L2_nrho_south",
    }


@pytest.mark.parametrize("name", NAMES)
def test_every_stored_member_closes(models, name):
    m = models[name].members
    mu = models[name].system.mu
    for s, period in zip(m["state"], m["period"], strict=True):
        assert np.linalg.norm(dynamics.propagate(s, period, mu) - s) <= 1e-11
    assert m["closure"].max() <= 1e-11
    assert np.allclose(dynamics.jacobi_constant(m["state"], mu), m["jacobi"], rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", NAMES)
def test_chi_and_nu_are_one_to_one(models, name):
    model = models[name]
    m, mu = model.members, model.system.mu
    assert np.all(np.diff(m["chi"]) > 0), "chi must increase strictly"
    spec = fam.get_spec(name)
    xl = lunar_gym.libration_points(mu)[spec.point - 1, 0]
    for i in np.linspace(0, len(m["period"]) - 1, 12).round().astype(int):
        t = np.linspace(0, m["period"][i], 3001)
        xs = dynamics.propagate(m["state"][i], m["period"][i], mu, t_eval=t)
        nu = np.unwrap(nu_angle(xs, spec.kind, xl, spec.branch, moon_x=1 - mu))
        d = np.diff(nu)
        assert np.all(d > 0) or np.all(d < 0), f"nu not monotone on member {i}"
        assert abs(abs(nu[-1] - nu[0]) - 2 * np.pi) < 1e-9


@pytest.mark.parametrize("name", NAMES)
def test_members_and_models_speak_one_vocabulary(models, name):
    model, spec = models[name], fam.get_spec(name)
    m = model.members
    assert set(m) == {
        "state", "period", "jacobi", "stability", "perilune", "chi", "chi_paper", "closure",
        "segments", "training",
    }  # fmt: skip
    every = catalogue.load_members(name)
    assert set(every) == set(m) - {"training"}
    assert model.chi_definition is spec.chi_definition
    assert model.branch == spec.branch and model.branch in (None, "north", "south")
    if spec.chi_definition is fam.ChiDefinition.PERILUNE_RADIUS:
        assert np.array_equal(m["chi"], m["perilune"])
    else:  # the model's chi is the paper's
        assert spec.chi_definition is fam.CHI_PAPER[spec.kind]
        assert np.array_equal(m["chi"], m["chi_paper"])
    entry = catalogue.read_manifest()["families"][name]
    assert entry["chi_definition"] == spec.chi_definition.value and "chi_paper_range_km" in entry


@pytest.mark.parametrize("kind,point", [(k, p) for k in ("halo", "nrho") for p in (1, 2)])
def test_north_members_mirror_south(models, kind, point):
    n = models[f"L{point}_{kind}_north"].members
    s = models[f"L{point}_{kind}_south"].members
    assert np.array_equal(n["state"], fam.mirror(s["state"]))
    assert np.all(n["state"][:, 2] > 0) and np.all(s["state"][:, 2] < 0)


@pytest.mark.parametrize("point", [1, 2])
def test_halo_nrho_boundary_is_onset_of_stability(models, point):
    halo = models[f"L{point}_halo_south"].members
    nrho = models[f"L{point}_nrho_south"].members
    # the boundary member ends one family and starts the other
    i_h = np.argmax(halo["perilune"] == halo["perilune"].min())
    i_n = np.argmax(nrho["perilune"] == nrho["perilune"].max())
    assert np.allclose(halo["state"][i_h], nrho["state"][i_n], atol=1e-12)
    assert abs(np.abs(nrho["stability"][i_n]).max() - 1) < 1e-6
    assert np.abs(halo["stability"]).max(axis=1).min() >= 1 - 1e-6  # HOs are unstable
    # Zimovan, Howell & Davis (2017) put the L2 boundary near 17,350 km perilune
    rp_km = models[f"L{point}_nrho_south"].system.to_km(nrho["perilune"][i_n])
    assert {1: 17_000 < rp_km < 21_000, 2: 16_000 < rp_km < 18_500}[point]


def test_nrho_extends_below_2000_km_altitude_and_holds_the_9_2(models):
    for name in ("L1_nrho_south", "L2_nrho_south"):
        m = models[name]
        alt = m.system.to_km(m.members["perilune"].min()) - m.system.secondary_radius_km
        assert alt <= 2000
    m = models["L2_nrho_south"]
    days = m.system.to_days(m.members["period"])
    rp = m.system.to_km(m.members["perilune"])
    i = np.argmin(abs(days - 6.5))
    assert abs(days[i] - 6.5) < 0.05 and 3000 < rp[i] < 3400


@pytest.mark.parametrize("name", ["L1_lyapunov", "L2_lyapunov"])
def test_lyapunov_families_start_small(models, name):
    m = models[name]
    assert m.system.to_km(m.members["chi_paper"].min()) < 2000


def _jpl_family(orbit):
    p = orbit["libration_point"]
    if orbit["family"] == "lyapunov":
        return f"L{p}_lyapunov"
    branch = "north" if orbit["branch"] == "N" else "south"
    return [f"L{p}_halo_{branch}", f"L{p}_nrho_{branch}"]


def test_every_jpl_reference_orbit_is_reproduced_through_the_cli(jpl, capsys):
    for orbit in jpl["orbits"]:
        names = _jpl_family(orbit)
        names = [names] if isinstance(names, str) else names
        periods = []
        for name in names:
            try:
                code = cli(
                    [
                        "orbit",
                        name,
                        "--jacobi",
                        repr(orbit["jacobi"]),
                        "--mu",
                        repr(jpl["mu"]),
                        "--json",
                    ]
                )
            finally:
                out = capsys.readouterr().out
            if code == 0:
                rows = json.loads(out)
                periods += [r["period"] for r in rows]
                for r in rows:
                    assert r["periodicity_error"] < 1e-11
                    assert abs(r["jacobi"] - orbit["jacobi"]) < 1e-12
        rel = min(abs(p - orbit["period"]) / orbit["period"] for p in periods)
        assert rel < 1e-8, (orbit["name"], periods)


@pytest.fixture(scope="module")
def jpl_sample():
    return json.loads((Path(__file__).parent / "data" / "jpl_catalogue_sample.json").read_text())


def _sample_in_families(sample):
    """(JPL family key, row, candidate family names) for every sampled JPL member that lies in the
    catalogue's families. JPL's L1 halo family goes on past its lowest perilune (orbits through the
    Moon that grow out to the Earth); the NRHO families end at that minimum, so the members after
    the sample's lowest perilune are outside them."""
    mu = sample["mu"]
    out = []
    for key, fam_ in sample["families"].items():
        rows = np.array(fam_["members"])
        p = fam_["libration_point"]
        if fam_["family"] == "lyapunov":
            out += [(key, r, [f"L{p}_lyapunov"]) for r in rows]
            continue
        branch = {"N": "north", "S": "south"}[fam_["branch"]]
        rp = [fam.perilune_radius(r[:6], r[7], mu, n_grid=512) for r in rows]
        last = int(np.argmin(rp))
        out += [(key, r, [f"L{p}_halo_{branch}", f"L{p}_nrho_{branch}"]) for r in rows[: last + 1]]
    return out


def _reproduced(row, names, mu, capsys):
    """Whether ``lunar-gym orbit NAME --jacobi C --mu MU`` gives JPL's period to 1e-8 for one of
    ``names``, and the relative period error of the best match."""
    best = np.inf
    for name in names:
        try:
            code = cli(["orbit", name, "--jacobi", repr(float(row[6])), "--mu", repr(mu), "--json"])
        finally:
            out = capsys.readouterr().out
        if code == 0:
            for r in json.loads(out):
                assert abs(r["jacobi"] - row[6]) < 1e-12
                best = min(best, abs(r["period"] - row[7]) / row[7])
    return best < 1e-8, best


def _reproduction_rate(sample, every, capsys):
    items = _sample_in_families(sample)
    picked = items[::every] if every > 1 else items
    misses = []
    for key, row, names in picked:
        ok, err = _reproduced(row, names, sample["mu"], capsys)
        if not ok:
            misses.append((key, float(row[6]), float(row[7]), err))
    return len(picked), misses


def test_jpl_sample_spans_the_families_whole_ranges(jpl_sample):
    fams = jpl_sample["families"]
    assert len(fams) == 6 and all(len(f["members"]) == 30 for f in fams.values())
    mu = jpl_sample["mu"]
    for f in fams.values():
        rows = np.array(f["members"])
        assert np.abs(dynamics.jacobi_constant(rows[:, :6], mu) - rows[:, 6]).max() < 1e-13
    for p in (1, 2):  # north and south rows mirror each other (a check of the copy)
        n = np.array(fams[f"halo-L{p}-N"]["members"])
        s = np.array(fams[f"halo-L{p}-S"]["members"])
        assert np.array_equal(n[:, :8], np.c_[fam.mirror(s[:, :6]), s[:, 6:8]])


def test_jpl_sample_is_reproduced_through_the_cli(jpl_sample, capsys):
    """A third of the sampled JPL members in the families, across every family's whole range,
    their ends included (the first members of the halo and Lyapunov families)."""
    n, misses = _reproduction_rate(jpl_sample, 3, capsys)
    assert n >= 40 and not misses, misses


@pytest.mark.slow
def test_every_sampled_jpl_member_is_reproduced_through_the_cli(jpl_sample, capsys):
    """All but JPL's lowest L2 NRHO (a perilune 29 km from the Moon's centre, where the shipped
    members do not re-correct for JPL's mu: `lunar-gym orbit --build` continues the family there),
    on either branch."""
    n, misses = _reproduction_rate(jpl_sample, 1, capsys)
    assert len(misses) <= 2 and all(m[1] == 3.15844451715308 for m in misses), misses


def test_stability_index_follows_jpl(jpl_sample):
    """JPL's index is (|lambda_max| + 1/|lambda_max|) / 2: 1 for a linearly stable orbit."""
    rows = np.array(jpl_sample["families"]["halo-L2-N"]["members"])
    mu = jpl_sample["mu"]
    for r in rows[[5, 12, 16, 19, 22]]:  # unstable halos, the stable boundary, NRHOs
        s = r[:6].copy()
        s[[1, 3, 5]] = 0.0
        prob = SymmetricOrbitProblem(mu, spatial=True)
        u, _ = newton(prob.residual, prob.unknowns(s, r[7]), fixed=0)
        _, m = dynamics.propagate(prob.state(u), 2 * u[-1], mu, stm=True)
        idx = fam.stability_index(fam.stability_indices(m))
        assert abs(idx - r[8]) <= 1e-6 * r[8], (idx, r[8])
    assert fam.stability_index([0.716, -0.3]) == 1.0


def test_differential_correction_recovers_jpl_states(jpl):
    mu = jpl["mu"]
    for orbit in jpl["orbits"]:
        s = np.array(orbit["state"])
        prob = SymmetricOrbitProblem(mu, spatial=abs(s[2]) > 0)
        u0 = prob.unknowns(s, orbit["period"])
        u0[-1] *= 1 + 1e-5  # start off the solution
        u, _ = newton(prob.residual, u0, fixed=0)
        assert abs(2 * u[-1] - orbit["period"]) / orbit["period"] < 1e-8


def test_orbit_cli_text_and_errors(capsys):
    assert cli(["orbit", "L2_nrho_south", "--period", "1.6"]) == 0
    out = capsys.readouterr().out
    assert "period" in out and "days" in out and "perilune radius" in out
    assert cli(["orbit", "L2_nrho_south", "--period", "9.0"]) == 2
    err = capsys.readouterr().err
    assert "spans period" in err
    assert cli(["orbit", "L2_nrho_south", "--period", "1.6", "--mu", "0.7"]) == 2
    assert "mu" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(["orbit", "L2_nrho_south"])


def test_orbit_cli_builds_another_mu_only_with_build_and_says_so(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("LUNAR_GYM_CACHE", str(tmp_path))
    calls = []
    monkeypatch.setattr(catalogue, "build_catalogue", lambda *a, **kw: calls.append((a, kw)))
    mu = CR3BPSystem.jpl().mu
    argv = ["orbit", "L2_nrho_south", "--period", "1.6", "--mu", repr(mu)]
    assert cli(argv) == 0  # the shipped members, re-corrected at JPL's mu
    assert not calls and "building" not in capsys.readouterr().err
    assert cli([*argv, "--build"]) == 0
    assert f"building L2_nrho_south for mu = {mu!r}" in capsys.readouterr().err
    ((args, kw),) = calls
    assert args[0].mu == mu and args[1] == ["L2_nrho_south"]
    assert kw["out_dir"] == catalogue.cache_dir(mu)


def test_families_list_json(capsys):
    assert cli(["families", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == NAMES
    for r in rows:
        for key in (
            "members",
            "jacobi_range",
            "period_range_days",
            "perilune_range_km",
            "model",
            "fit_max_position_km",
            "fit_max_velocity_mps",
        ):
            assert key in r
        assert r["model"]["members"] > 50 and r["members"] >= r["model"]["members"]
        assert "chi_range" in r["model"] and "jacobi_range" in r["model"]
    assert cli(["families", "list"]) == 0
    out = capsys.readouterr().out
    assert "L2_nrho_south" in out and "members" in out and "family models" in out


@pytest.fixture(scope="module")
def members():
    return {name: catalogue.load_members(name) for name in NAMES}


@pytest.mark.parametrize("name", ["L1_lyapunov", "L2_lyapunov"])
def test_large_lyapunov_members_close_arc_by_arc(members, name):
    m = members[name]
    mu = CR3BPSystem.earth_moon().mu
    multi = np.flatnonzero(m["segments"] > 1)
    assert multi.size > 20 and np.all(np.diff(multi) == 1) and multi[-1] == len(m["chi"]) - 1
    single = np.flatnonzero(m["segments"] == 1)
    assert m["closure"][single].max() <= fam.LYAPUNOV_CLOSURE_LIMIT
    assert m["closure"][multi].max() <= 1e-11  # per arc
    for i in multi[:: max(1, multi.size // 4)]:
        prob = fam.member_problem(mu, False, m["segments"][i])
        u = prob.unknowns(m["state"][i], m["period"][i])
        u, _ = newton(prob.residual, u, fixed=0)
        assert prob.defects(u).max() <= 1e-11
        assert abs(2 * u[-1] - m["period"][i]) < 1e-10
        # Jacobi conserved along every arc
        c = [dynamics.jacobi_constant(dynamics.propagate(x, u[-1] / prob.segments, mu), mu)
             for x in prob.patches(u)]  # fmt: skip
        assert np.abs(np.array(c) - m["jacobi"][i]).max() < 1e-12


@pytest.mark.parametrize("name", NAMES)
def test_members_are_one_continuous_family(members, models, name):
    m = members[name]
    assert np.all(np.diff(m["chi"]) > 0)
    model = models[name].members
    assert np.isin(model["chi"], m["chi"]).all()  # the model's members are members
    # continuity: no jumps in period, Jacobi constant or state between neighbours
    for key in ("period", "jacobi"):
        d = np.abs(np.diff(m[key]))
        assert d.max() < 0.05 * (m[key].max() - m[key].min()) + 1e-9, key


def test_members_reach_jpl_extents(members):
    system = CR3BPSystem.earth_moon()
    km = system.to_km
    # the halo families start next to the bifurcation (apex within 100 km of the plane)
    for p in (1, 2):
        z0 = np.abs(members[f"L{p}_halo_south"]["state"][:, 2]).min()
        assert km(z0) < 100
    # the NRHOs go down inside the Moon, to JPL's lowest perilunes (L2: 29 km; L1: its minimum)
    assert km(members["L2_nrho_south"]["perilune"].min()) < 30
    assert km(members["L1_nrho_north"]["perilune"].min()) < 700
    # the Lyapunov families out to JPL's largest members (periods 7.45 and 8.21 TU)
    assert members["L1_lyapunov"]["period"].max() > 7.44
    assert members["L2_lyapunov"]["period"].max() > 8.21


def test_unknown_family_lists_valid_names():
    with pytest.raises(ValueError, match="L2_halo_south"):
        lunar_gym.load_family("L2_halo")


def test_missing_and_corrupt_data_name_the_rebuild_command(tmp_path):
    shutil.copytree(catalogue.DATA_DIR, tmp_path / "data")
    f = tmp_path / "data" / "L1_lyapunov.npz"
    f.write_bytes(f.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(ValueError, match="lunar-gym families build --family L1_lyapunov"):
        catalogue.load_family("L1_lyapunov", data_dir=tmp_path / "data")
    f.unlink()
    with pytest.raises(FileNotFoundError, match="lunar-gym families build --family L1_lyapunov"):
        catalogue.load_family("L1_lyapunov", data_dir=tmp_path / "data")
    (tmp_path / "data" / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt"):
        catalogue.load_family("L1_lyapunov", data_dir=tmp_path / "data")


@pytest.mark.slow  # about 135 s; the default suite builds a family end to end in
# tests/test_family_catalogue.py::test_other_mu_builds_and_caches_a_model_matching_jpl
def test_rebuilding_a_family_matches_the_shipped_one(tmp_path, models):
    built = catalogue.build_catalogue(
        CR3BPSystem.earth_moon(), ["L2_lyapunov"], out_dir=tmp_path, progress=False
    )
    new = catalogue.load_family("L2_lyapunov", data_dir=tmp_path)
    old = models["L2_lyapunov"]
    assert new.members["state"].shape == old.members["state"].shape
    assert np.abs(new.members["state"] - old.members["state"]).max() < 1e-11
    chi = np.linspace(*old.chi_range, 7)
    nu = np.linspace(-np.pi, np.pi, 7, endpoint=False)
    assert np.abs(new.evaluate(chi, nu) - old.evaluate(chi, nu)).max() < 1e-9
    shipped = catalogue.read_manifest()["families"]["L2_lyapunov"]
    assert built["L2_lyapunov"]["report"]["members"] == shipped["members"]


@pytest.mark.parametrize(
    "name", ["L2_nrho_south", "L1_nrho_north", "L2_halo_south", "L1_halo_north"]
)
def test_jacobi_conserved_over_ten_periods_of_stored_members(models, name):
    m = models[name].members
    mu = models[name].system.mu
    # the member closest to the Moon is the hardest for the integrator
    for i in (int(np.argmin(m["perilune"])), len(m["period"]) // 2):
        t = np.linspace(0, 10 * m["period"][i], 801)
        c = dynamics.jacobi_constant(dynamics.propagate(m["state"][i], t[-1], mu, t_eval=t), mu)
        assert np.abs(c - m["jacobi"][i]).max() < 1e-11


def test_models_pickle(models):
    import pickle

    model = models["L2_halo_south"]
    clone = pickle.loads(pickle.dumps(model))
    chi = np.linspace(*model.chi_range, 5)
    assert np.array_equal(clone.evaluate(chi, 0.3), model.evaluate(chi, 0.3))


def test_family_is_a_single_monotone_curve(models):
    # chi orders the members; an independent quantity must follow the same order
    for name, other in (
        ("L1_lyapunov", "perilune"),
        ("L2_lyapunov", "perilune"),
        ("L1_halo_south", "perilune"),
        ("L2_halo_north", "perilune"),
        ("L1_nrho_south", "chi_paper"),
        ("L2_nrho_north", "chi_paper"),
    ):
        d = np.diff(models[name].members[other])
        assert np.all(d < 0) or np.all(d > 0), name


def test_exact_member_match_is_returned_once(models):
    period = models["L2_nrho_south"].members["period"][300]
    recs = catalogue.find_members("L2_nrho_south", period=period)
    assert len(recs) == 1 and recs[0]["period"] == pytest.approx(period, rel=1e-13)


def test_orbit_cli_chi_range_is_in_km(capsys):
    assert cli(["orbit", "L2_nrho_south", "--chi", "50000"]) == 2
    err = capsys.readouterr().err
    assert "50,000.000 km" in err and " 29.1" in err and "17,390" in err
    assert cli(["orbit", "L2_halo", "--period", "3"]) == 2
    assert "L2_halo_south" in capsys.readouterr().err
    assert cli(["orbit", "L2_nrho_south", "--period", "nan"]) == 2
    assert "finite" in capsys.readouterr().err
