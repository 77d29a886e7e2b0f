"""The family catalogue: build, fit, write, read and check the shipped data; load models, find members.

Above :mod:`lunar_gym.orbits.families` (what a family is and how its members are computed) and
:mod:`lunar_gym.family_model` (the fit X = P(chi, nu)), this module turns continuation groups into
fitted :class:`~lunar_gym.family_model.FamilyModel` s and keeps them on disk:

* :func:`build_catalogue` computes the members of each family, trims and splits them (every other
  member is held out), samples them in nu, fits the default and the paper's basis and reports the
  held-out errors; a south family's model is its north twin's, mirrored exactly.
* :func:`write_catalogue` / :func:`read_manifest` / :func:`load_family`: one ``<family>.npz`` per
  family and ``manifest.json`` (mu, ranges, held-out errors, SHA-256 checksums) in ``data/`` for
  the shipped mu, or in the cache (:func:`cache_dir`) for another mu.
* :func:`find_members`: members with a given Jacobi constant, chi or period, corrected afresh.

Members and models
------------------
The member records of a family reach further than its model: the Lyapunov families down to the
smallest amplitudes and out (by multiple shooting) to JPL's largest members, the halo families back
to the bifurcation with the Lyapunov family and the NRHOs down to their lowest perilunes. The family
model is fitted on a sub-range of them (:func:`model_records`: the ranges of
:data:`LYAPUNOV_MODEL_RANGE`, :data:`HALO_START_KM` and :data:`NRHO_MODEL_MIN_ALTITUDE_KM`), where
it holds its held-out accuracy; :func:`load_members` gives every member, :func:`load_family` the
model (whose ``members`` are those it was fitted on).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from lunar_gym import dynamics
from lunar_gym.cache import cache_subdir
from lunar_gym.family_model import FamilyModel, fit_submanifold, nu_angle
from lunar_gym.orbits.correction import CorrectionError
from lunar_gym.orbits.families import (
    FAMILY_SPECS,
    FamilySpec,
    build_members,
    chi_value,
    continue_lyapunov,
    correct_on_plane,
    get_spec,
    member_problem,
    member_properties,
    records_to_arrays,
    sample_member,
    solve_along,
)
from lunar_gym.system import PAPER_MU, CR3BPSystem
from lunar_gym.validation import check_choice, check_flag, check_number

__all__ = [
    "HALO_START_KM",
    "LYAPUNOV_MODEL_RANGE",
    "NRHO_MODEL_MIN_ALTITUDE_KM",
    "model_records",
    "load_members",
    "SAMPLES_PER_MEMBER",
    "FORMAT_VERSION",
    "DATA_DIR",
    "fit_family",
    "held_out_errors",
    "build_catalogue",
    "twin_family",
    "write_catalogue",
    "read_manifest",
    "cache_dir",
    "is_built",
    "load_family",
    "find_members",
]

log = logging.getLogger(__name__)

#: Where the halo families start (their chi, the apex distance, km, per libration point): the
#: first members far enough from the Lyapunov bifurcation that nu (the YZ-plane angle) is well
#: conditioned, chosen by the held-out errors of the default basis (README, Choices).
HALO_START_KM = {1: 15_000.0, 2: 20_000.0}
#: The Lyapunov models' range: from chi (amplitude) ``start_km`` over the single-shooting members
#: up to a period of ``max_period`` TU (the extent of the catalogue before multiple shooting).
LYAPUNOV_MODEL_RANGE = {"start_km": 1_500.0, "max_period": 4.4}
#: The NRHO models end at this perilune altitude (km); the members go on to the lowest perilunes.
NRHO_MODEL_MIN_ALTITUDE_KM = 1_000.0
#: Fit samples per member (uniform in nu) and the training / held-out split (every other member).
SAMPLES_PER_MEMBER = 128
#: Version of the data files and manifest (2: members' ``chi`` and ``chi_paper``, branches
#: ``north`` / ``south``, named chi definitions; 3: every member in ``catalogue/``, the model's
#: sub-range in ``model/``, the members' ``segments``).
FORMAT_VERSION = 3


def _nu_fun(spec: FamilySpec, mu: float):
    xl = dynamics.libration_points(mu)[spec.point - 1, 0]
    return lambda states: nu_angle(states, spec.kind, xl, spec.branch, moon_x=1.0 - mu)


def _piece_edges(chi: np.ndarray, pieces: int) -> np.ndarray:
    """Sub-manifold edges with equal member counts (chi sorted ascending)."""
    idx = np.linspace(0, len(chi) - 1, pieces + 1).round().astype(int)
    return chi[idx]


def fit_family(
    spec: FamilySpec,
    arrays: dict[str, np.ndarray],
    samples: list[tuple[np.ndarray, np.ndarray]],
    system: CR3BPSystem,
    basis: str,
    orders: tuple,
    pieces: int,
):
    """Fit a :class:`~lunar_gym.family_model.FamilyModel` on the training members.

    ``arrays['training']`` marks the members used; sub-manifold edges have equal training-member
    counts (an edge member belongs to both pieces' fits). Returns the model.
    """
    member_chi = arrays["chi"]
    train = np.flatnonzero(arrays["training"])
    edges = _piece_edges(member_chi[train], pieces)
    chi = np.concatenate([np.full(len(samples[i][0]), member_chi[i]) for i in train])
    nu = np.concatenate([samples[i][0] for i in train])
    states = np.concatenate([samples[i][1] for i in train])
    fits = [
        fit_submanifold(chi, nu, states, edges[j], edges[j + 1], basis=basis, orders=orders)
        for j in range(pieces)
    ]
    nu0, nu1 = samples[0][0][:2]
    return FamilyModel(
        name=spec.name,
        system=system,
        pieces=fits,
        members=arrays,
        chi_definition=spec.chi_definition,
        kind=spec.kind,
        libration_point=f"L{spec.point}",
        branch=spec.branch,
        nu_direction=1 if np.angle(np.exp(1j * (nu1 - nu0))) > 0 else -1,
        metadata={"basis": basis, "orders": list(orders), "pieces": pieces},
    )


def held_out_errors(model, arrays, samples, system: CR3BPSystem) -> dict[str, float]:
    """Max and RMS position (km) and velocity (m/s) errors of ``model`` on the held-out members."""
    test = np.flatnonzero(~arrays["training"])
    dp, dv = [], []
    for i in test:
        nu, x = samples[i]
        pred = model.evaluate(np.full(nu.shape, arrays["chi"][i]), nu)
        dp.append(np.linalg.norm(pred[:, :3] - x[:, :3], axis=1))
        dv.append(np.linalg.norm(pred[:, 3:] - x[:, 3:], axis=1))
    dp = system.to_km(np.concatenate(dp))
    dv = system.to_mps(np.concatenate(dv))
    return {
        "max_position_km": float(dp.max()),
        "rms_position_km": float(np.sqrt(np.mean(dp**2))),
        "max_velocity_mps": float(dv.max()),
        "rms_velocity_mps": float(np.sqrt(np.mean(dv**2))),
        "held_out_members": int(len(test)),
    }


def model_records(spec: FamilySpec, records: list[dict], system: CR3BPSystem) -> list[dict]:
    """The members (sorted by chi) a family's model is fitted on: see the module docstring."""
    if spec.kind == "halo":
        start = system.from_km(HALO_START_KM[spec.point])
        return [r for r in records if r["chi"] >= start]
    if spec.kind == "nrho":
        floor = system.from_km(system.secondary_radius_km + NRHO_MODEL_MIN_ALTITUDE_KM)
        return [r for r in records if r["perilune"] >= floor]
    start = system.from_km(LYAPUNOV_MODEL_RANGE["start_km"]) * (1.0 - 1e-9)
    out = []
    for r in records:
        if r["chi"] < start:
            continue
        if r["segments"] != 1 or r["period"] > LYAPUNOV_MODEL_RANGE["max_period"]:
            break
        out.append(r)
    return out


def _prepare(spec: FamilySpec, records: list[dict], system: CR3BPSystem):
    """Trim, split and sample one family's members: (arrays, samples) of the model's members."""
    records = model_records(spec, records, system)
    arrays = records_to_arrays(records)
    n = len(records)
    arrays["training"] = (np.arange(n) % 2 == 0) | (np.arange(n) == n - 1)
    nu_fun = _nu_fun(spec, system.mu)
    samples = []
    for r in records:
        nu, x, _ = sample_member(r["state"], r["period"], system.mu, nu_fun, SAMPLES_PER_MEMBER)
        samples.append((nu, x))
    return arrays, samples


def build_catalogue(
    system: CR3BPSystem | None = None,
    names: list[str] | None = None,
    out_dir=None,
    progress: bool | None = None,
) -> dict[str, dict]:
    """Build families, fit their models and (with ``out_dir``) write the data files and manifest.

    Deterministic: the same system and code give the same members and coefficients. Returns, per
    family, ``{"model": FamilyModel, "report": manifest entry}``.
    """
    from tqdm.auto import tqdm

    system = system or CR3BPSystem.earth_moon()
    names = list(FAMILY_SPECS) if names is None else [get_spec(n).name for n in names]
    groups = sorted({get_spec(n).group for n in names})
    out: dict[str, dict] = {}
    disable = None if progress is None else not progress
    with tqdm(total=len(names), desc="families", unit="family", disable=disable) as bar:
        lyapunov: dict[int, np.ndarray] = {}
        for group in groups:
            point = int(group[1])
            if point not in lyapunov:
                lyapunov[point] = continue_lyapunov(system, point)
            fitted: dict[str, tuple] = {}
            for name, records in build_members(system, group, lyapunov[point]).items():
                if name not in names and twin_family(name) not in names:
                    continue
                spec = get_spec(name)
                arrays, samples = _prepare(spec, records, system)
                twin = fitted.get(twin_family(name))
                if twin is None:
                    model = fit_family(
                        spec, arrays, samples, system, spec.basis, spec.orders, spec.pieces
                    )
                    paper = fit_family(
                        spec, arrays, samples, system, "paper", spec.paper_orders, spec.paper_pieces
                    )
                else:  # the mirror image of an already fitted family: mirror its coefficients
                    model, paper = (_mirrored_model(spec, m, arrays) for m in twin)
                fitted[name] = (model, paper)
                if name not in names:
                    continue
                report = _report(spec, arrays, system)
                every = records_to_arrays(records)
                report["catalogue"] = _extent(every, system)
                report["fit"] = {
                    "default": {
                        "basis": spec.basis,
                        "orders": list(spec.orders),
                        "pieces": spec.pieces,
                        **held_out_errors(model, arrays, samples, system),
                    },
                    "paper": {
                        "basis": "paper",
                        "orders": list(spec.paper_orders),
                        "pieces": spec.paper_pieces,
                        **held_out_errors(paper, arrays, samples, system),
                    },
                }
                report["fit_max_position_km"] = report["fit"]["default"]["max_position_km"]
                report["fit_max_velocity_mps"] = report["fit"]["default"]["max_velocity_mps"]
                out[name] = {
                    "model": model, "paper_model": paper, "report": report, "members": every,
                }  # fmt: skip
                bar.update(1)
    if out_dir is not None:
        write_catalogue(out, system, out_dir)
    return out


def twin_family(name: str) -> str | None:
    """The name of the z-mirrored twin family (north <-> south), or None for planar families."""
    if name.endswith("_north"):
        return name[: -len("north")] + "south"
    if name.endswith("_south"):
        return name[: -len("south")] + "north"
    return None


def _mirrored_model(spec: FamilySpec, model, arrays: dict[str, np.ndarray]):
    """The model of the mirrored family: P'(chi, nu) = mirror(P(chi, nu)), exactly.

    nu is defined so that mirrored states share nu (:mod:`lunar_gym.family_model`), hence negating
    the z and vz coefficients of every piece gives the mirrored family's fit.
    """
    sign = np.array([1.0, 1.0, -1.0, 1.0, 1.0, -1.0])
    pieces = [replace(p, coefficients=p.coefficients * sign) for p in model.pieces]
    return FamilyModel(
        name=spec.name,
        system=model.system,
        pieces=pieces,
        members=arrays,
        chi_definition=model.chi_definition,
        kind=model.kind,
        libration_point=model.libration_point,
        branch=spec.branch,
        nu_direction=model.nu_direction,
        metadata=model.metadata,
    )


def _report(spec: FamilySpec, arrays: dict[str, np.ndarray], system: CR3BPSystem) -> dict:
    chi = arrays["chi"]
    return {
        "name": spec.name,
        "kind": spec.kind,
        "libration_point": spec.point,
        "branch": spec.branch,
        "members": int(len(chi)),
        "training_members": int(arrays["training"].sum()),
        "chi_definition": spec.chi_definition.value,
        "chi_range": [float(chi[0]), float(chi[-1])],
        "chi_range_km": [float(system.to_km(chi[0])), float(system.to_km(chi[-1]))],
        "chi_paper_range_km": [
            float(system.to_km(arrays["chi_paper"].min())),
            float(system.to_km(arrays["chi_paper"].max())),
        ],
        "jacobi_range": [float(arrays["jacobi"].min()), float(arrays["jacobi"].max())],
        "period_range_days": [
            float(system.to_days(arrays["period"].min())),
            float(system.to_days(arrays["period"].max())),
        ],
        "perilune_range_km": [
            float(system.to_km(arrays["perilune"].min())),
            float(system.to_km(arrays["perilune"].max())),
        ],
        "max_closure": float(arrays["closure"].max()),
        "pieces": spec.pieces,
    }


def _extent(arrays: dict[str, np.ndarray], system: CR3BPSystem) -> dict:
    """Every member's extent (the manifest's ``catalogue`` entry)."""
    return {
        "members": int(len(arrays["chi"])),
        "chi_range_km": [float(system.to_km(arrays["chi"].min())),
                         float(system.to_km(arrays["chi"].max()))],
        "jacobi_range": [float(arrays["jacobi"].min()), float(arrays["jacobi"].max())],
        "period_range_days": [float(system.to_days(arrays["period"].min())),
                              float(system.to_days(arrays["period"].max()))],
        "perilune_range_km": [float(system.to_km(arrays["perilune"].min())),
                              float(system.to_km(arrays["perilune"].max()))],
        "max_closure": float(arrays["closure"].max()),
        "multiple_shooting_members": int(np.sum(arrays["segments"] > 1)),
    }  # fmt: skip


# ------------------------------------------------------------------------------------ data files
#: The shipped catalogue: one ``.npz`` per family and the manifest (``lunar_gym/data``).
DATA_DIR = Path(__file__).resolve().parent / "data"
MANIFEST = "manifest.json"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_catalogue(built: dict[str, dict], system: CR3BPSystem, out_dir) -> Path:
    """Write one ``<family>.npz`` per family and update ``manifest.json`` in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / MANIFEST
    manifest = json.loads(path.read_text()) if path.exists() else {}
    if (
        manifest.get("mu") not in (None, system.mu)
        or manifest.get("format_version") != FORMAT_VERSION
    ):
        manifest = {}
    manifest.update(
        {
            "format_version": FORMAT_VERSION,
            "mu": system.mu,
            "length_unit_km": system.length_unit_km,
            "time_unit_s": system.time_unit_s,
            "built_with": "lunar-gym families build",
        }
    )
    fams = manifest.setdefault("families", {})
    for name, item in built.items():
        file = out_dir / f"{name}.npz"
        arrays = {f"model/{k}": v for k, v in item["model"].to_arrays().items()}
        # the paper's basis ships too (selectable with load_family(..., basis="paper")); its
        # members are the same, so only the fit is stored
        arrays.update(
            {
                f"paper/{k}": v
                for k, v in item["paper_model"].to_arrays().items()
                if "member" not in k
            }
        )
        arrays.update({f"catalogue/{k}": v for k, v in item["members"].items()})
        with open(file, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        entry = dict(item["report"])
        entry["file"] = file.name
        entry["sha256"] = _sha256(file)
        fams[name] = entry
    manifest["families"] = {k: fams[k] for k in FAMILY_SPECS if k in fams}
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path


def _rebuild_hint(name: str, mu: float | None = None) -> str:
    extra = "" if mu is None or mu == PAPER_MU else f" --mu {mu!r}"
    return f"rebuild it with `lunar-gym families build --family {name}{extra}`"


def read_manifest(data_dir=None) -> dict:
    """The shipped manifest (or the one in ``data_dir``); clear error if missing or corrupt."""
    path = Path(data_dir or DATA_DIR) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(
            f"family catalogue manifest {path} is missing; rebuild it with `lunar-gym families build`"
        ) from None
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"family catalogue manifest {path} is corrupt ({exc}); rebuild it with "
            "`lunar-gym families build`"
        ) from None
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"family catalogue {path} has format version {manifest.get('format_version')!r}, this "
            f"lunar_gym reads version {FORMAT_VERSION}; rebuild it with `lunar-gym families build`"
        )
    return manifest


def cache_dir(mu: float) -> Path:
    """Where catalogues for a mu other than the shipped one are built and kept."""
    return cache_subdir(f"mu_{mu!r}")


def _cached(folder: Path, name: str) -> bool:
    """Whether ``folder`` holds a current-format catalogue listing family ``name``."""
    try:
        return name in read_manifest(folder)["families"]
    except (FileNotFoundError, ValueError):  # none yet, or stale: a build rewrites it
        return False


def _build_hint(name: str, mu: float, call: str | None = None) -> str:
    """The two ways to build family ``name`` at ``mu`` (``call`` or load_family's), for messages."""
    call = call or f"load_family({name!r}, system, build=True)"
    return (
        f"build it once (a continuation and fits, then cached in {cache_dir(mu)}) with "
        f"{call} or `lunar-gym families build --family {name} --mu {mu!r}`"
    )


def is_built(name: str, system: CR3BPSystem | None = None) -> bool:
    """Whether family ``name`` is available at ``system``'s mu without building it: shipped, or
    built before and cached (see :func:`cache_dir`)."""
    spec = get_spec(name)
    system = system or CR3BPSystem.earth_moon()
    return system.mu == read_manifest()["mu"] or _cached(cache_dir(system.mu), spec.name)


def load_family(
    name: str,
    system: CR3BPSystem | None = None,
    data_dir=None,
    basis: str = "default",
    *,
    build: bool = False,
):
    """The fitted :class:`~lunar_gym.family_model.FamilyModel` of family ``name``.

    With the default system (the paper's mu) the shipped data are loaded. Another mu needs the
    family built for it: once built it is cached under ``$LUNAR_GYM_CACHE`` (default
    ``~/.cache/lunar_gym``, :func:`cache_dir`) and loaded from there. A family not built yet raises
    ``FileNotFoundError`` naming both ways to build it, unless ``build`` is True: then it is built
    now (continuation and fits, the cost of ``lunar-gym families build`` for one continuation
    group; logged at WARNING level with the cache folder). ``basis="paper"`` gives the fit in the paper's MPR basis (stored next to the
    default, with its own held-out errors in the manifest). ``data_dir`` reads a catalogue folder
    as it is (never building).
    """
    check_choice(basis, "basis", ("default", "paper"))
    build = check_flag(build, "build")
    spec = get_spec(name)
    system = system or CR3BPSystem.earth_moon()
    if data_dir is None:
        shipped_mu = read_manifest()["mu"]
        if shipped_mu == system.mu:
            data_dir = DATA_DIR
        else:
            data_dir = cache_dir(system.mu)
            if not _cached(data_dir, spec.name):
                if not build:
                    raise FileNotFoundError(
                        f"family {spec.name} is not built for mu = {system.mu!r} (the shipped "
                        f"catalogue is for mu = {shipped_mu!r}); "
                        + _build_hint(spec.name, system.mu)
                    )
                log.warning(
                    "building family %s for mu = %r (not shipped); cached in %s",
                    spec.name,
                    system.mu,
                    data_dir,
                )
                build_catalogue(system, [spec.name], out_dir=data_dir, progress=False)
    manifest = read_manifest(data_dir)
    if manifest["mu"] != system.mu:
        raise ValueError(f"catalogue in {data_dir} is for mu = {manifest['mu']}, not {system.mu}")
    entry = manifest["families"].get(spec.name)
    file = Path(data_dir) / f"{spec.name}.npz"
    if entry is None or not file.exists():
        raise FileNotFoundError(
            f"data file {file} for family {spec.name} is missing; "
            + _rebuild_hint(spec.name, system.mu)
        )
    if _sha256(file) != entry["sha256"]:
        raise ValueError(
            f"data file {file} is corrupt (checksum mismatch); "
            + _rebuild_hint(spec.name, system.mu)
        )
    try:
        with np.load(file) as data:
            stored = {}
            for key in data.files:
                group, field = key.split("/", 1)
                stored.setdefault(group, {})[field] = data[key]
        arrays = stored["model"]
        if basis == "paper":  # the paper's fit, with the same members
            members = {k: v for k, v in arrays.items() if k.startswith("member")}
            arrays = {**stored["paper"], **members}
        return FamilyModel.from_arrays(arrays, system)
    except Exception as exc:  # a file that passes the checksum but does not parse
        raise ValueError(
            f"data file {file} cannot be read ({exc}); " + _rebuild_hint(spec.name, system.mu)
        ) from exc


def load_members(name: str, system: CR3BPSystem | None = None, data_dir=None) -> dict:
    """Every member of family ``name`` (arrays by field, one row per member, sorted by chi).

    The records reach beyond the model's range (module docstring). With the default system the
    shipped data are read; another mu reads the family built for it (cached, see
    :func:`load_family`), which must exist. ``data_dir`` reads a catalogue folder as it is.
    """
    spec = get_spec(name)
    model = load_family(spec.name, system, data_dir)
    system = model.system
    if data_dir is None:
        data_dir = DATA_DIR if system.mu == read_manifest()["mu"] else cache_dir(system.mu)
    file = Path(data_dir) / f"{spec.name}.npz"  # its checksum was verified by load_family
    with np.load(file) as data:
        return {k[len("catalogue/") :]: data[k] for k in data.files if k.startswith("catalogue/")}


class _FamilyPath:
    """A family's members as a path along which ``key`` (``jacobi``, ``chi`` or ``period``) is
    searched at ``system``'s mu.

    A member's key there is its stored value when the mu is the catalogue's (``recorrect`` False)
    and it was shot in one arc; otherwise the member is first re-corrected, at that mu, on the
    plane through it normal to the family (so that it keeps its place along the family), and its
    key computed afresh. Members are corrected on demand and once each: the search corrects only
    those near the target (:meth:`window`).
    """

    def __init__(self, spec, arrays, key, system, recorrect: bool):
        self.spec, self.arrays, self.key, self.system = spec, arrays, key, system
        self.recorrect = recorrect
        self.stored = np.asarray(arrays[key], dtype=float)
        self.n = self.stored.size
        self._members: dict = {}

    def problem(self, *members):
        """The correction problem of members ``members`` (the most arcs of any of them)."""
        n = max(int(self.arrays["segments"][i]) for i in members)
        return member_problem(self.system.mu, self.spec.spatial, n)

    def key_of(self, prob, u) -> float:
        """The key of the member with unknowns ``u`` of ``prob``."""
        s = prob.state(u)
        if self.key == "jacobi":
            return float(dynamics.jacobi_constant(s, self.system.mu))
        if self.key == "period":
            return 2.0 * float(u[-1])
        spec = self.spec
        return chi_value(spec.chi_definition, s, 2.0 * u[-1], spec.point, self.system.mu)

    def member(self, i: int):
        """(problem, unknowns, key) of member ``i`` at the mu, or None if it does not correct."""
        if i not in self._members:
            self._members[i] = self._correct(i)
        return self._members[i]

    def _correct(self, i: int):
        prob = self.problem(i)
        u = prob.unknowns(self.arrays["state"][i], self.arrays["period"][i])
        if not self.recorrect and prob.segments == 1:
            return prob, u, float(self.stored[i])
        lo, hi = max(i - 1, 0), min(i + 1, self.n - 1)
        ulo, uhi = (
            prob.unknowns(self.arrays["state"][j], self.arrays["period"][j]) for j in (lo, hi)
        )
        t = uhi - ulo
        try:
            v = correct_on_plane(prob, u, t / np.linalg.norm(t))
        except CorrectionError as exc:
            log.info("%s member %d does not correct at mu = %r: %s", self.spec.name, i,
                     self.system.mu, exc)  # fmt: skip
            return None

        def orbit(w):  # the crossing state and the period (a multiple-shooting member's patches
            return np.r_[prob.state(w), 2.0 * w[-1]]  # move much further under a change of mu)

        if np.linalg.norm(orbit(v) - orbit(u)) > np.linalg.norm(orbit(uhi) - orbit(ulo)):
            log.info("%s member %d moves past its neighbours when corrected at mu = %r: it "
                     "converged onto another orbit", self.spec.name, i, self.system.mu)  # fmt: skip
            return None
        return prob, v, self.key_of(prob, v)

    def shift(self, i: int) -> float:
        """How far member ``i``'s key moved from the stored one (0 where it does not correct)."""
        m = self.member(i)
        return 0.0 if m is None else abs(m[2] - self.stored[i])

    def window(self, seed: int, distance: np.ndarray) -> list[int]:
        """The members about ``seed`` whose key may have crossed a value at this mu: outwards while
        the stored key's ``distance`` from it is within three times the shift of the member or of
        the one before it, and one member more on each side. A seed too far for its own shift to cross is alone (a stored
        key, which does not shift, has its neighbours)."""
        reach = 3.0 * self.shift(seed)
        if 0 < reach < distance[seed]:
            return [seed]
        members = [seed]
        for step in (-1, 1):
            j, near = seed + step, reach
            while 0 <= j < self.n:
                members.append(j)
                shift = 3.0 * self.shift(j)
                if distance[j] > max(near, shift):
                    break
                j, near = j + step, shift
        return members

    def runs(self, members) -> list[list[int]]:
        """``members`` in family order, split where they are not consecutive or do not correct."""
        out, run = [], []
        for i in sorted(set(members)):
            if self.member(i) is None or (run and i != run[-1] + 1):
                if len(run) > 0:
                    out.append(run)
                run = [] if self.member(i) is None else [i]
            else:
                run.append(i)
        return out + ([run] if run else [])

    def pair(self, *members):
        """A common problem of ``members`` and their unknowns in it, converged there (a member
        shot in fewer arcs is re-expressed in the problem's arcs and converged on the plane normal
        to the chord between the first and the last)."""
        prob = self.problem(*members)
        us = []
        for i in members:
            p, v, _ = self.member(i)
            us.append(v if p.segments == prob.segments else prob.unknowns(p.state(v), 2 * v[-1]))
        if any(self.member(i)[0].segments != prob.segments for i in members):
            t = (us[-1] - us[0]) / np.linalg.norm(us[-1] - us[0])
            us = [correct_on_plane(prob, u, t) for u in us]
        return prob, us

    def extremum(self, k: int, sign: float):
        """The member of largest ``sign * key`` along the family between members ``k - 1`` and
        ``k + 1`` (a fold of the key there): (problem, unknowns, key), by bounded Brent on the
        chord between them, each point converged on the plane normal to it. None when a point does
        not converge."""
        from scipy.optimize import minimize_scalar

        prob, (ua, ub) = self.pair(k - 1, k + 1)
        chord = ub - ua
        t = chord / np.linalg.norm(chord)

        def at(lam):
            return correct_on_plane(prob, ua + lam * chord, t)

        try:
            best = minimize_scalar(lambda lam: -sign * self.key_of(prob, at(lam)),
                                   bounds=(0.0, 1.0), method="bounded",
                                   options={"xatol": 1e-10})  # fmt: skip
            u = at(float(best.x))
        except CorrectionError:
            return None
        return prob, u, self.key_of(prob, u)


def _seeds(d: np.ndarray) -> list[int]:
    """Where to look for a target along stored keys at distance ``d`` (key - target): the members
    of every sign change and every member nearest the target locally (a local minimum of ``|d|``,
    the family's ends included: a fold or an end that may reach it at another mu)."""
    a = np.abs(d)
    change = np.flatnonzero(d[:-1] * d[1:] <= 0)
    if a.size == 1:
        return [0]
    local = np.flatnonzero(np.r_[a[0] <= a[1], (a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:]),
                                 a[-1] <= a[-2]])  # fmt: skip
    return sorted(set(change.tolist()) | set((change + 1).tolist()) | set(local.tolist()))


def _matches(path: _FamilyPath, target: float) -> list[dict]:
    """Every member of the family along ``path`` whose key equals ``target``, in family order.

    The members near the target are corrected at the path's mu (:meth:`_FamilyPath.window`) and
    bracketed there: each sign change of key - target between neighbours is solved by regula falsi
    along the family (:func:`solve_along`); where the key has a local extremum among them short of
    the target (a fold, where the family turns back in the key), the extremum is refined
    (:meth:`_FamilyPath.extremum`) and, if it passes the target, both members on either side of it
    are solved for.
    """
    d = path.stored - target
    members = []
    for seed in _seeds(d):
        members += path.window(seed, np.abs(d))
    found = []
    for run in path.runs(members):
        c = np.array([path.member(i)[2] for i in run]) - target
        for k, i in enumerate(run):
            if c[k] == 0.0:
                found.append((float(i), *path.member(i)[:2]))
            if k + 1 < len(run) and c[k] * c[k + 1] < 0:
                found += _solve_pair(path, i, i + 1, target)
            if 0 < k < len(run) - 1:
                found += _fold(path, i, c[k - 1 : k + 2], target)
    out = []
    for _, prob, u in sorted((f for f in found if f[2] is not None), key=lambda f: f[0]):
        rec = member_properties(prob.state(u), 2.0 * u[-1], path.system, path.spec, prob.segments)
        if rec["closure"] > 1e-11:
            log.warning("%s member with %s = %r closes only to %.1e", path.spec.name, path.key,
                        target, rec["closure"])  # fmt: skip
        out.append(rec)
    return out


def _solve_pair(path: _FamilyPath, i: int, j: int, target: float) -> list:
    """The member between neighbours ``i`` and ``j`` (corrected at the path's mu) whose key is
    ``target``: [(position, problem, unknowns)], empty if the pair no longer straddles it once
    both are in one problem."""
    prob, (ua, ub) = path.pair(i, j)

    def h(u):
        return path.key_of(prob, u) - target

    if np.sign(h(ua)) == np.sign(h(ub)):
        return []
    return [(0.5 * (i + j), prob, solve_along(prob, ua, ub, h))]


def _fold(path: _FamilyPath, k: int, c: np.ndarray, target: float) -> list:
    """The members about member ``k`` whose key is ``target`` where the key has a local extremum
    at ``k`` among its neighbours that falls short of the target (``c``: key - target of members
    ``k - 1``, ``k``, ``k + 1``), but by less than the key changes between them: the extremum
    refined, and the member on each side of it if it passes the target (one, if it is the
    target)."""
    sign = np.sign(c[1] - c[0])
    if sign == 0 or np.sign(c[1] - c[2]) != sign or np.sign(c[1]) != -sign:
        return []  # not an extremum, or one beyond the target (its crossings are bracketed)
    if abs(c[1]) > max(abs(c[1] - c[0]), abs(c[1] - c[2])):
        return []
    ext = path.extremum(k, sign)
    if ext is None:
        return []
    prob, ue, value = ext
    if np.sign(value - target) == -sign:
        return []  # the fold falls short of the target
    if value == target:
        return [(float(k), prob, ue)]
    _, (ua, ub) = path.pair(k - 1, k + 1)

    def h(u):
        return path.key_of(prob, u) - target

    return [(k - 0.5, prob, solve_along(prob, ua, ue, h)),
            (k + 0.5, prob, solve_along(prob, ue, ub, h))]  # fmt: skip


def _nearest_correcting(path: _FamilyPath, index: int) -> tuple[int, int]:
    """The member nearest ``index`` towards the family's middle that corrects at the path's mu
    (members through the Moon, the deep NRHOs, may not: 30 km from its centre a mu change of 6e-7
    moves the state a whole orbit's worth) and how many members it passes over; found by galloping
    then bisection, supposing the failures contiguous from ``index``; (index, n) when none does."""
    step = 1 if index < path.n // 2 else -1
    if path.member(index) is not None:
        return index, 0
    bad, k = 0, 1  # member index + step * bad fails; index + step * k is the next tried
    while 0 <= index + step * k < path.n and path.member(index + step * k) is None:
        bad, k = k, 2 * k
    if not 0 <= index + step * k < path.n:
        k = (path.n - 1 - index) if step > 0 else index
        if path.member(index + step * k) is None:
            return index, path.n
    while k - bad > 1:
        mid = (bad + k) // 2
        bad, k = (mid, k) if path.member(index + step * mid) is None else (bad, mid)
    return index + step * k, k


def _span(path: _FamilyPath) -> tuple[float, float, int]:
    """The least and the largest key of the family's members at the path's mu, a fold's extremum
    refined, so that every value between them is found by :func:`_matches`; and how many members
    past either end do not correct at that mu (there the family is not searched)."""
    out, skipped = [], 0
    for index, sign in ((int(np.argmin(path.stored)), -1.0), (int(np.argmax(path.stored)), 1.0)):
        index, n = _nearest_correcting(path, index)
        skipped += n
        if n >= path.n:
            out.append(float(path.stored[index]))
            continue
        members = path.window(index, np.abs(path.stored - path.stored[index]))
        ok = [i for i in members if path.member(i) is not None]
        best = max(ok, key=lambda i: sign * path.member(i)[2])
        value = path.member(best)[2]
        if 0 < best < path.n - 1 and {best - 1, best + 1} <= set(ok):
            ext = path.extremum(best, sign)
            if ext is not None and sign * ext[2] > sign * value:
                value = ext[2]
        out.append(value)
    return out[0], out[1], skipped


def find_members(
    name: str,
    *,
    jacobi: float | None = None,
    chi: float | None = None,
    period: float | None = None,
    system: CR3BPSystem | None = None,
    build: bool = False,
) -> list[dict]:
    """Every member of family ``name`` with the given Jacobi constant, chi or period, corrected afresh.

    Exactly one of ``jacobi`` (nondimensional), ``chi`` (the model's chi, LU) or
    ``period`` (TU) is given. Members are bracketed on the shipped catalogue and converged by
    regula falsi along the family; where the value lies past a fold of the key between stored
    members (the L1 NRHO family's largest Jacobi constant), the fold is refined and both members
    about it are returned. With a ``system`` of another mu the members near the value are first
    re-corrected for that mu and bracketed there (enough for small changes, such as the paper's mu
    to JPL's; members that do not re-correct, such as the L2 NRHOs passing within 80 km of the
    Moon's centre at JPL's mu, are left out); when that finds nothing, the family built at that mu is searched if it
    is cached, or if ``build`` is True (then it is built now: :func:`load_family` with
    ``build=True``). A Jacobi constant or a period can match several members. Returns member
    records (:func:`member_properties`) in family order; raises ``ValueError`` when nothing
    matches, giving the span of the key over the members searched, within which every value has
    its members.
    """
    spec = get_spec(name)
    given = {
        k: v for k, v in (("jacobi", jacobi), ("chi", chi), ("period", period)) if v is not None
    }
    if len(given) != 1:
        raise ValueError(f"give exactly one of jacobi, chi, period (got {sorted(given) or 'none'})")
    ((key, target),) = given.items()
    target = check_number(target, key)
    build = check_flag(build, "build")
    system = system or CR3BPSystem.earth_moon()
    same_mu = system.mu == read_manifest()["mu"]
    path = _FamilyPath(spec, load_members(spec.name), key, system, recorrect=not same_mu)
    out = _matches(path, target)
    searched_built = same_mu
    if not out and not same_mu and (build or is_built(spec.name, system)):
        load_family(spec.name, system, build=build)
        path = _FamilyPath(spec, load_members(spec.name, system), key, system, recorrect=False)
        out = _matches(path, target)
        searched_built = True
    if not out:
        lo, hi, skipped = _span(path)
        if key == "chi":
            span = (
                f"chi {system.to_km(lo):,.3f} .. {system.to_km(hi):,.3f} km ({spec.chi_definition})"
            )
            asked = f"chi = {system.to_km(target):,.3f} km"
        else:
            span = f"{key} {lo:.12g} .. {hi:.12g}" + (" TU" if key == "period" else "")
            asked = f"{key} = {target!r}"
        message = f"no member of {spec.name} has {asked}; the family spans {span}"
        if skipped:
            message += (
                f" but for {skipped} members at its ends that do not re-correct at that mu (they "
                "are not searched)"
            )
        if not searched_built:
            message += (
                f" (the shipped members, re-corrected for mu = {system.mu!r}); to search the "
                f"family continued at that mu, "
                + _build_hint(
                    spec.name,
                    system.mu,
                    "find_members(..., build=True) (`lunar-gym orbit --build`)",
                )
            )
        raise ValueError(message)
    return out
