"""Sphinx configuration of the lunar_gym docs.

Build (from the repository root; warnings are errors)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

Generated at build time, not kept in git: ``docs/envs/*.rst`` (one page per registered env id, made
from the registry and the env class by :func:`write_env_pages`) and ``docs/api/`` (one page per
module, by autosummary from the packages).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import inspect
import io
import os
import pkgutil
import re
import sys
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive
from docutils.statemachine import StringList

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))  # the tree being documented, also when it is not installed

import gymnasium as gym  # noqa: E402
import matplotlib.image  # noqa: E402
import numpy as np  # noqa: E402

import lunar_gym  # noqa: E402  (registers the env ids)
from lunar_gym.envs import ENV_IDS, FamilyKeepingEnv  # noqa: E402
from lunar_gym.envs.render import Renderer  # noqa: E402
from lunar_gym.envs.spec import ObservationLayout  # noqa: E402
from lunar_gym.orbits.families import ChiDefinition  # noqa: E402

project = "lunar_gym"
author = "lunar_gym developers"
copyright = "lunar_gym developers"  # noqa: A001  (Sphinx's name)
release = version = lunar_gym.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinxarg.ext",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = ["_build", "auto_examples/*.ipynb", "auto_examples/*.py", "auto_examples/*.zip"]
html_theme = "furo"
html_title = f"lunar_gym {release}"
html_theme_options = {"navigation_with_keys": True}
#: The env pages' animations (``make.sh videos``), copied into ``_static`` when there are any.
VIDEOS = DOCS / "figures" / "videos"
html_static_path = [str(VIDEOS.relative_to(DOCS))] if any(VIDEOS.glob("*.mp4")) else []

# -- The tutorials: examples/ as a gallery (sphinx-gallery) -------------------------------------
# The examples run, and their figures are embedded, only when LUNAR_GYM_DOCS_GALLERY asks for it
# (1: every example but the training one; all: that one too, about two minutes of PPO); otherwise
# the pages, their code and the notebooks are made without running anything, which keeps the
# docs build of the tests (tests/test_docs.py) fast.
GALLERY = os.environ.get("LUNAR_GYM_DOCS_GALLERY", "")
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/[^/]+\.py$" if GALLERY == "all" else r"/(?![0-9]*_?train_)[^/]+\.py$",
    "plot_gallery": GALLERY in ("1", "all"),
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "default_thumb_file": str(DOCS / "figures" / "family_L2_halo_south.png"),
    "matplotlib_animations": False,
    "show_memory": False,
}

# Every reference to an object of the project must resolve. References to other projects' objects
# (numpy, gymnasium, casadi, ...) cannot, as the docs are built offline (no intersphinx
# inventories): only those are let through, by only_project_references below.
nitpicky = True

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_preserve_defaults = True
autosummary_generate = True
# The module pages list submodules by walking the packages (respecting __all__ would list only the
# submodules a package imports by name); autodoc still documents each module's __all__.
autosummary_ignore_module_all = True

napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
# The env manual's sections (Gymnasium's), rendered as plain sections; "Arguments" would otherwise
# be read as a parameter list, and the manual's arguments are prose with defaults and units.
napoleon_custom_sections = [
    "Description",
    "Action Space",
    "Observation Space",
    "Rewards",
    "Starting State",
    "Episode End",
    "Arguments",
    "Version History",
]

myst_heading_anchors = 3


# -- API reference: one page per module, each object documented once --------------------------

PACKAGES = ("lunar_gym", "controllers")
#: The env id whose page holds the manual (the env class's one autodoc).
MANUAL_ID = "lunar_gym/FamilyKeeping-v0"


def page_name(env_id: str) -> str:
    """The page of an env id: ``lunar_gym/L2Halo-v0`` is ``envs/L2Halo-v0``."""
    return env_id.split("/")[-1]


def public_modules():
    """Every public module of the packages (no ``_x`` path component), in order."""
    names = []
    for pkg in PACKAGES:
        names.append(pkg)
        mod = importlib.import_module(pkg)
        for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return names


def defined_in(obj) -> str | None:
    """The module that defines ``obj`` (a class or a function, numba's included), else None."""
    if inspect.ismodule(obj) or not hasattr(obj, "__qualname__"):
        return None
    return getattr(obj, "__module__", None)


def documented_elsewhere() -> dict[str, list[tuple[str, str]]]:
    """Per module, the names of its ``__all__`` that it imports from another module, each with
    where it is documented: where it is defined, so that no object is described twice (the
    module's page links them). The env class is documented once, on the FamilyKeeping-v0 page."""
    manual = f":doc:`the env manual </envs/{page_name(MANUAL_ID)}>`"
    out: dict[str, list[tuple[str, str]]] = {}
    for name in public_modules():
        mod = importlib.import_module(name)
        for attr in getattr(mod, "__all__", ()):
            obj = getattr(mod, attr)
            if obj is FamilyKeepingEnv:
                out.setdefault(name, []).append((attr, manual))
            elif defined_in(obj) not in (None, name):
                out.setdefault(name, []).append((attr, f":mod:`{defined_in(obj)}`"))
    return out


autosummary_context = {"documented_elsewhere": documented_elsewhere()}


def lookup(dotted: str):
    """``(obj, owner)`` for the object named ``dotted`` (``pkg.module.attr...``) and the last
    module or class on the way to it, or None."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = owner = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return None
            if inspect.ismodule(obj) or inspect.isclass(obj):
                owner = obj
            obj = getattr(obj, attr)
        return obj, owner
    return None


def referenced(node):
    """``(name, obj)`` for the project's object a Python reference names, read where it is
    written (the current class, then the current module, then the name as given); ``(name,
    None)`` for a name under the project's packages that names nothing; None for other projects'
    objects (numpy's, gymnasium's, ...), for other names that name nothing, and for the words of
    a type description that are not classes (``array (n_terms, 3)``)."""
    target = node["reftarget"].lstrip("~.")
    module, cls = node.get("py:module"), node.get("py:class")
    candidates = [f"{module}.{cls}.{target}"] if module and cls else []
    candidates += [f"{module}.{target}"] if module else []
    for name in [*candidates, target]:
        found = lookup(name)
        if found is None:
            continue
        obj, owner = found
        if node.get("reftype") == "class" and not inspect.isclass(obj):
            return None
        home = defined_in(obj) or (obj.__name__ if inspect.ismodule(obj) else None)
        home = home or defined_in(owner) or getattr(owner, "__name__", "")
        return (name, obj) if home.split(".")[0] in PACKAGES else None
    return (target, None) if target.split(".")[0] in PACKAGES else None


def resolve_reexport(app, env, node, contnode):
    """Resolve a reference to a re-exported or imported name (``lunar_gym.FamilyModel``, or
    ``propagate`` in a module that imports it) to the object's own documentation."""
    if node.get("refdomain") != "py":
        return None
    found = referenced(node)
    if found is None or found[1] is None or defined_in(found[1]) is None:
        return None
    canonical = f"{defined_in(found[1])}.{found[1].__qualname__}"
    if canonical == found[0]:
        return None
    new = node.deepcopy()
    new["reftarget"] = canonical
    new["py:module"] = new["py:class"] = None
    domain = env.get_domain("py")
    hits = domain.resolve_any_xref(env, node["refdoc"], app.builder, canonical, new, contnode)
    return hits[0][1] if hits else None


def only_project_references(app, domain, node):
    """Keep the warning of a Python reference that does not resolve only when it names the
    project's object; other projects' objects cannot resolve offline (no intersphinx)."""
    if node.get("refdomain") == "py" and referenced(node) is None:
        return True
    return None


def third_party_docstrings(app, what, name, obj, options, lines):
    """A method of ours without a docstring inherits its base's; one inherited from another
    project (``gymnasium.Env.step``, in that project's docstring style) becomes a line naming it."""
    if what != "method" or getattr(obj, "__doc__", "") is not None or not lines:
        return
    owner, method = name.rsplit(".", 1)
    cls = (lookup(owner) or (None,))[0]
    for base in inspect.getmro(cls)[1:] if inspect.isclass(cls) else ():
        if getattr(base.__dict__.get(method), "__doc__", None):
            if base.__module__.split(".")[0] not in PACKAGES:
                lines[:] = [f"``{base.__module__}.{base.__qualname__}.{method}``: see there."]
            return


# -- The env pages, generated from the registry ------------------------------------------------


def env_page(env_id: str) -> tuple[str, bytes]:
    """One env's page in Gymnasium's manner (a description, a picture, the table, then the
    manual) and its picture (PNG): what ``render_mode="rgb_array"`` draws at a family point."""
    spec = gym.spec(env_id)
    env = gym.make(env_id)
    try:
        model = env.unwrapped.model
        action_space, observation_space = env.action_space, env.observation_space
    finally:
        env.close()
    system = model.system
    chi_km = [system.to_km(c) for c in model.chi_range]
    days = [system.to_days(f(model.members["period"])) for f in (np.min, np.max)]
    chi_definition = ChiDefinition(model.chi_definition)
    renderer = Renderer(model, "rgb_array")
    x = model.evaluate(np.full(1, np.mean(model.chi_range)), np.zeros(1))[0]
    renderer.start(x, x)
    picture = io.BytesIO()
    matplotlib.image.imsave(picture, renderer.frame(), format="png")

    title = page_name(env_id)
    kwargs = ", ".join(f"{k}={v!r}" for k, v in spec.kwargs.items()) or "no arguments"
    lines = [title, "=" * len(title), ""]
    if env_id == MANUAL_ID:
        lines.append(
            "Keep a spacecraft anywhere in a family of periodic orbits of the Earth-Moon CR3BP "
            "(any family of the catalogue through ``family=``, ``lunar_gym.families()``): every "
            "step an impulse, the truth propagated under a disturbance, an EKF update from range "
            "and line-of-sight measurements, and a reward on the true distance to the family. "
            f"By default the family is ``{model.name}``."
        )
    else:
        lines.append(
            f"Keep a spacecraft in the ``{model.name}`` family: registered as "
            f"``{MANUAL_ID}`` with ``{kwargs}`` (:data:`lunar_gym.envs.ENV_IDS`), so everything "
            f"in :doc:`the manual <{page_name(MANUAL_ID)}>` holds."
        )
    lines += [
        f"{len(model.members['period'])} members, chi (``{chi_definition.value}``: "
        f"{rst_text(chi_definition.description)}) from {chi_km[0]:,.0f} to {chi_km[1]:,.0f} km, periods "
        f"{days[0]:.2f} to {days[1]:.2f} days.",
        "",
        f".. image:: {title}.png",
        f"   :alt: {model.name}: members of the family in the xy, xz and yz planes, km",
        "",
        ".. list-table::",
        "   :stub-columns: 1",
        "",
        "   * - Action Space",
        f"     - ``{action_space}``",
        "   * - Observation Space",
        f"     - ``{observation_space}``",
        "   * - import",
        f'     - ``gymnasium.make("{env_id}")``',
        "   * - vector env",
        f'     - ``gymnasium.make_vec("{env_id}", num_envs=64, '
        'vectorization_mode="vector_entry_point")``',
        "",
    ]
    lines += animation(title)
    if env_id == MANUAL_ID:
        lines += [".. autoclass:: lunar_gym.envs.FamilyKeepingEnv", ""]
    else:
        lines += id_sections(env_id, title)
    return "\n".join(lines), picture.getvalue()


def animation(title: str) -> list[str]:
    """The page's animation: ``docs/figures/videos/<title>.mp4`` (``make.sh videos``: the NMPC
    flying the env, rendered by ``render_mode="rgb_array"``) as an HTML video, when it exists;
    the picture above stands in for it otherwise."""
    if not (VIDEOS / f"{title}.mp4").is_file():
        return []
    return [
        "Animation", "---------", "",
        f"The env as ``render_mode=\"rgb_array\"`` draws it, flown by {video_controller(title)} "
        "(``docs/figures/make.sh videos``: ``lunar-gym simulate --video``).", "",
        ".. raw:: html", "",
        f'   <video controls loop muted playsinline style="width: 100%" '
        f'src="../_static/{title}.mp4"></video>', "",
    ]  # fmt: skip


def video_controller(title: str) -> str:
    """Who flies an env's animation (as ``make.sh videos`` chooses)."""
    if title.startswith(("GatewayNRHO", "BicircularNRHO")):
        return "the NMPC about the baseline (``baseline``) for two revolutions"
    return "the paper's NMPC (``fixed_chi``) for two revolutions"


def setting_docs() -> dict[str, tuple[str, str]]:
    """Every env setting's (meaning, unit), from the parts' field declarations."""
    import dataclasses

    from lunar_gym.envs.settings import PARTS

    return {
        f.name: (f.metadata["doc"], f.metadata.get("unit", ""))
        for part in PARTS
        for f in dataclasses.fields(part)
        if "doc" in f.metadata
    }


def short(value) -> str:
    """A setting's value as a literal of at most 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def version_history(title: str) -> list[str]:
    """The manual's Version History items that concern ``title``: those naming it, and for a v0 id
    the items of v0 (which every v0 id shares)."""
    doc = inspect.getdoc(FamilyKeepingEnv)
    section = doc.split("Version History\n---------------\n", 1)[1]
    section = re.split(r"\n\S[^\n]*\n-{3,}\n", section, maxsplit=1)[0]  # up to the next header
    items = [i.strip() for i in re.split(r"^\* ", section.strip(), flags=re.M) if i.strip()]
    mine = [
        f"* {i}"
        for i in items
        if f"``{title}``" in i or (title.endswith("-v0") and i.startswith("v0"))
    ]
    return [line for item in mine for line in item.splitlines()]


def id_sections(env_id: str, title: str) -> list[str]:
    """The sections of a registered id's page that are its own: its rewards' and episode end's
    values, the arguments it is registered with and its version history; the rest is the
    manual's."""
    env = gym.make(env_id)
    try:
        flat = env.unwrapped.config.flat()
    finally:
        env.close()
    to = "baseline's nearest point" if flat["reference"] == "baseline" else "family"
    steps = flat["revolutions"] * flat["impulses_per_rev"]
    manual = f":doc:`the manual <{page_name(MANUAL_ID)}>`"
    docs = setting_docs()
    lines = [
        "Rewards", "-------", "",
        f"As in {manual} (task ``{flat['task']}``), with ``reward_alive`` {flat['reward_alive']:g}, "
        f"``distance_scale_km`` {flat['distance_scale_km']:g}, ``distance_cap`` "
        f"{flat['distance_cap']:g}, ``dv_weight`` {flat['dv_weight']:g}, ``dv_scale_mps`` "
        f"{flat['dv_scale_mps']:g} and ``termination_penalty`` {flat['termination_penalty']}; "
        f"d is the true distance to the {to}.", "",
        "Episode End", "-----------", "",
        f"Terminated when the true distance to the {to} exceeds ``tube_radius_km`` = "
        f"{flat['tube_radius_km']:g} km, on an impact, or when the family's range or the "
        f"propagation ends ({manual}); truncated after ``revolutions`` x ``impulses_per_rev`` = "
        f"{flat['revolutions']:g} x {flat['impulses_per_rev']:g} = {steps:g} steps.", "",
        "Arguments", "---------", "",
        f"``gymnasium.make(\"{env_id}\", ...)`` takes every setting of {manual}'s Arguments; the id "
        f"is ``{MANUAL_ID}`` with these:", "",
        ".. list-table::", "   :header-rows: 1", "   :widths: 24 30 46", "",
        "   * - setting", "     - value", "     - meaning",
    ]  # fmt: skip
    for name, value in gym.spec(env_id).kwargs.items():
        meaning, unit = docs.get(name, ("", ""))
        lines += [f"   * - ``{name}``", f"     - ``{short(value)}``" + (f" {unit}" if unit else ""),
                  f"     - {rst_text(meaning) if '``' not in meaning else meaning}"]  # fmt: skip
    lines += ["", "Version History", "---------------", "", *version_history(title), ""]
    return lines


def rst_text(text: str) -> str:
    """Plain text (a message string) as reStructuredText: ``|x|`` is no substitution reference."""
    return text.replace("|", "\\|")


def write_env_pages(app) -> None:
    """Write ``docs/envs/<id>.rst`` and ``<id>.png`` for every registered id and the index of
    them (a file is rewritten only when its content changed; pages of ids no longer registered
    are removed)."""
    folder = DOCS / "envs"
    folder.mkdir(exist_ok=True)
    files: dict[str, str | bytes] = {}
    for env_id in ENV_IDS:
        files[f"{page_name(env_id)}.rst"], files[f"{page_name(env_id)}.png"] = env_page(env_id)
    toc = "\n".join(f"   {page_name(i)}" for i in ENV_IDS)
    files["index.rst"] = (
        "Environments\n============\n\n"
        "``import lunar_gym`` registers these ids (:data:`lunar_gym.envs.ENV_IDS`). One step is "
        "one control interval; the manual is on the FamilyKeeping-v0 page.\n\n"
        f".. toctree::\n   :maxdepth: 1\n\n{toc}\n"
    )
    for old in folder.iterdir():
        if old.name not in files:
            old.unlink()
    for name, content in files.items():
        path = folder / name
        data = content.encode() if isinstance(content, str) else content
        if not path.exists() or path.read_bytes() != data:
            path.write_bytes(data)


class ObservationTable(Directive):
    """``.. observation-table::``: the observation layout's table
    (:meth:`lunar_gym.envs.spec.ObservationLayout.table`, markdown) as a reStructuredText table."""

    def run(self):
        rows = [
            [cell.strip() for cell in line.strip().strip("|").split("|")]
            for line in ObservationLayout.table().splitlines()
        ]
        header, body = rows[0], rows[2:]
        text = [".. list-table::", "   :header-rows: 1", ""]
        for row in [header, *body]:
            text += [f"   * - {row[0]}"] + [f"     - {cell}" for cell in row[1:]]
        node = nodes.container()
        self.state.nested_parse(StringList(text), self.content_offset, node)
        return node.children


class SettingsTable(Directive):
    """``.. settings-table::``: every setting of the env, part by part, with its default, unit and
    meaning (:meth:`lunar_gym.envs.settings.Part.table`)."""

    def run(self):
        from lunar_gym.envs.settings import PARTS

        text = [".. list-table::", "   :header-rows: 1", "   :widths: 24 14 8 54", "",
                "   * - setting", "     - default", "     - unit", "     - meaning"]  # fmt: skip
        for part in PARTS:
            text += part.table().splitlines()
        node = nodes.container()
        self.state.nested_parse(StringList(text), self.content_offset, node)
        return node.children


def results_tables():
    """``docs/figures/tables.py`` as a module (it is a script, not a package's module)."""
    spec = importlib.util.spec_from_file_location("results_tables", DOCS / "figures" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class ResultsTable(Directive):
    """````{results-table} NAME[:FILE]````: what ``python docs/figures/tables.py NAME[:FILE]``
    prints (Markdown tables and lines made from the data files of ``docs/figures/``), parsed in
    place, so that a results page's tables are its data's at every build. Only in MyST pages
    (the printed text is Markdown); a name not in ``TABLES`` or a missing data file fails the
    build."""

    required_arguments = 1

    def run(self):
        tables = results_tables()
        name, _, file = self.arguments[0].partition(":")
        if name not in tables.TABLES:
            raise self.error(f"results-table: no table {name!r}; tables.py has {tables.TABLES}")
        if not type(self.state).__module__.startswith("myst_parser"):
            raise self.error("results-table: only in MyST (Markdown) pages")
        printed = io.StringIO()
        try:
            with contextlib.redirect_stdout(printed):
                getattr(tables, name)(*([file] if file else []))
        except FileNotFoundError as exc:
            raise self.error(f"results-table {self.arguments[0]}: no data {exc.filename}") from None
        node = nodes.container(classes=["results-table"])
        self.state.nested_parse(
            StringList(printed.getvalue().splitlines()), self.content_offset, node
        )
        return [node]


def setup(app):
    app.connect("builder-inited", write_env_pages)
    app.connect("missing-reference", resolve_reexport)
    app.connect("warn-missing-reference", only_project_references)
    app.connect("autodoc-process-docstring", third_party_docstrings)
    app.add_directive("observation-table", ObservationTable)
    app.add_directive("settings-table", SettingsTable)
    app.add_directive("results-table", ResultsTable)
    return {"parallel_read_safe": True}
