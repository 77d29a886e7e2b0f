"""`lunar-gym orbit --jacobi` at the families' ends: a fold of the Jacobi constant and the
bifurcation, where the members re-corrected for another mu no longer bracket the target where the
stored ones do (issue 31, item 10)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from lunar_gym import catalogue
from lunar_gym.cli import main as cli

JPL_MU = 0.01215058560962404


@pytest.fixture(scope="module")
def ends():
    return json.loads((Path(__file__).parent / "data" / "jpl_family_ends.json").read_text())


def _orbit(capsys, family, jacobi):
    """The members ``lunar-gym orbit FAMILY --jacobi C --mu JPL`` prints, or its error line."""
    code = cli(["orbit", family, "--jacobi", repr(jacobi), "--mu", repr(JPL_MU), "--json"])
    out = capsys.readouterr()
    return (json.loads(out.out), "") if code == 0 else (None, out.err)


def test_the_copied_rows_keep_their_jacobi_constants(ends):
    from lunar_gym import dynamics

    for f in ends["families"].values():
        rows = np.array(f["members"])
        assert np.abs(dynamics.jacobi_constant(rows[:, :6], ends["mu"]) - rows[:, 6]).max() < 1e-13


@pytest.mark.parametrize("branch", ["south", "north"])
def test_jpl_members_at_the_fold_and_the_bifurcation_are_found(ends, capsys, branch):
    """The JPL members nearest the L1 NRHO family's fold of the Jacobi constant (both sides) and
    the L2 halo family's first two (the first beyond the stored members' largest Jacobi constant at
    the shipped mu) give JPL's period to 2e-12, on either branch (the north rows are the south
    ones mirrored, as JPL's are)."""
    cases = [("L1_nrho", r) for r in ends["families"]["halo-L1-S"]["members"][1:3]]
    cases += [("L2_halo", r) for r in ends["families"]["halo-L2-S"]["members"]]
    for family, row in cases:
        rows, err = _orbit(capsys, f"{family}_{branch}", row[6])
        assert rows is not None, err
        for r in rows:
            assert abs(r["jacobi"] - row[6]) < 1e-12 and r["periodicity_error"] < 1e-11
        best = min(abs(r["period"] - row[7]) / row[7] for r in rows)
        assert best < 2e-12, (family, row[6], [r["period"] for r in rows])


def test_the_two_issue_members_are_found_between_their_jpl_neighbours(ends, capsys):
    """The two commands of issue 31: at the fold every member with that Jacobi constant (two),
    each between the JPL members about the fold in period; at the bifurcation one, between JPL's
    first two members. (JPL's own rows at these two Jacobi constants are not in the repository's
    data: the API serves them, the copies here hold evenly spaced samples.)"""
    rows, err = _orbit(capsys, "L1_nrho_north", 3.00401510849738)
    assert rows is not None and len(rows) == 2, err
    lo, hi = sorted(r[7] for r in ends["families"]["halo-L1-S"]["members"][1:3])
    for r in rows:
        assert abs(r["jacobi"] - 3.00401510849738) < 1e-12 and r["periodicity_error"] < 1e-11
        assert lo < r["period"] < hi
    rows, err = _orbit(capsys, "L2_halo_north", 3.15211325933595)
    assert rows is not None and len(rows) == 1, err
    lo, hi = sorted(r[7] for r in ends["families"]["halo-L2-S"]["members"])
    assert abs(rows[0]["jacobi"] - 3.15211325933595) < 1e-12 and lo < rows[0]["period"] < hi


def test_the_span_an_error_prints_is_true(capsys):
    """Beyond the fold the answer is an error whose span excludes the value, and a value just
    inside that span has its members (two, one on each side of the fold)."""
    rows, err = _orbit(capsys, "L1_nrho_north", 3.0040160)
    assert rows is None
    hi = float(re.search(r"spans jacobi [0-9.]+ \.\. ([0-9.]+)", err).group(1))
    assert hi < 3.0040160
    rows, err = _orbit(capsys, "L1_nrho_north", hi - 1e-10)
    assert rows is not None and len(rows) == 2, err


def test_a_fold_is_refined_at_the_shipped_mu_too():
    """Between the stored members about the fold the family reaches a larger Jacobi constant than
    any of them (by about 1e-8 here): a value there has its two members, between those members."""
    members = catalogue.load_members("L1_nrho_south")
    k = int(np.argmax(members["jacobi"]))
    target = float(members["jacobi"][k]) + 5e-9
    recs = catalogue.find_members("L1_nrho_south", jacobi=target)
    assert len(recs) == 2
    lo, hi = sorted(members["period"][[k - 1, k + 1]])
    for r in recs:
        assert abs(r["jacobi"] - target) < 1e-12 and lo < r["period"] < hi
    with pytest.raises(ValueError, match="spans jacobi"):
        catalogue.find_members("L1_nrho_south", jacobi=target + 1e-7)


def test_members_that_do_not_re_correct_are_named_and_left_out_of_the_span(capsys):
    """The deepest L2 NRHOs pass within 30-80 km of the Moon's centre, where a mu change of 6e-7
    moves a member's state a whole orbit's worth, so they do not re-correct: JPL's lowest member
    is not found without building the family at JPL's mu, and the span printed is the searched
    members' (it excludes that member's Jacobi constant) and says how many were left out."""
    rows, err = _orbit(capsys, "L2_nrho_north", 3.15844451715308)
    assert rows is None and "do not re-correct" in err and "--build" in err
    hi = float(re.search(r"spans jacobi [0-9.]+ \.\. ([0-9.]+)", err).group(1))
    assert hi < 3.15844451715308
