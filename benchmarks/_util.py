"""Helpers shared by the benchmarks: timing, recorded figures, and comparing two trees in one run.

Every benchmark records its headline figures with :func:`record` and runs through :func:`run`,
which adds two options:

``--json``
    print the recorded figures as one JSON line at the end (what ``--compare`` reads);
``--compare REF``
    measure this tree against git revision ``REF`` (or the checkout at path ``REF``, whose
    caches then last between comparisons) in the same run: the benchmark script runs alternately
    under this tree's package and under a temporary worktree of ``REF`` (``--rounds`` times each,
    after a warm-up run each for the numba and heyoka caches), and a table of the medians, their
    ratio and the median of the rounds' paired ratios is printed. The script is this tree's, so it
    must only use what both trees offer.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_MARK = "BENCHMARK-JSON "
_RESULTS: dict[str, tuple[float, str, bool]] = {}


def median_time(fun, repeats: int = 7, number: int = 1) -> float:
    """Median wall time of ``fun()`` in seconds over ``repeats`` runs of ``number`` calls each."""
    fun()  # warm-up: compilation, caches
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fun()
        runs.append((time.perf_counter() - t0) / number)
    return statistics.median(runs)


def record(key: str, value: float, unit: str, higher_is_better: bool = True) -> float:
    """Keep a headline figure for ``--json`` / ``--compare``; returns the value."""
    _RESULTS[key] = (float(value), unit, higher_is_better)
    return value


def _run_tree(tree: Path, script: Path, argv: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, str(script), *argv, "--json"], env=env, capture_output=True, text=True,
        cwd=tree,
    )  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"{script.name} failed under {tree}:\n{out.stderr[-3000:]}")
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith(_MARK))
    return json.loads(line[len(_MARK) :])


def _rounds(trees: dict, script: Path, argv: list[str], rounds: int) -> dict[str, list[dict]]:
    """Each tree's runs, alternating, after a warm-up run of each (their numba caches)."""
    for t in trees.values():
        _run_tree(t, script, argv)
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    for _ in range(rounds):
        for label, t in trees.items():
            runs[label].append(_run_tree(t, script, argv))
    return runs


def _compare(ref: str, script: Path, argv: list[str], rounds: int) -> None:
    if Path(ref).is_dir():  # a checkout of the other tree (its caches kept between comparisons)
        runs = _rounds({"ref": Path(ref), "this": ROOT}, script, argv, rounds)
        sha = subprocess.run(["git", "-C", ref, "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True).stdout.strip()  # fmt: skip
    else:
        with tempfile.TemporaryDirectory(prefix="lunar_gym_ref_") as tmp:
            tree = Path(tmp) / "tree"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), ref],
                           check=True, capture_output=True)  # fmt: skip
            try:
                runs = _rounds({"ref": tree, "this": ROOT}, script, argv, rounds)
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                                str(tree)], capture_output=True)  # fmt: skip
        sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", ref],
                             capture_output=True, text=True).stdout.strip()  # fmt: skip
    print(f"{script.name}: this tree against {ref} ({sha}), medians of {rounds} alternating runs "
          "(paired: the median of each round's ratio, this run against the ref run beside it)")  # fmt: skip
    print(f"{'figure':<52} {'ref':>14} {'this':>14} {'this / ref':>11} {'paired':>8}")
    for key, (_, unit, higher) in runs["this"][0].items():
        med = {k: statistics.median(r[key][0] for r in v if key in r) for k, v in runs.items()}
        ratio = med["this"] / med["ref"] if med["ref"] else float("nan")
        pairs = [t[key][0] / f[key][0] for t, f in zip(runs["this"], runs["ref"], strict=True)
                 if key in t and key in f and f[key][0]]  # fmt: skip
        paired = statistics.median(pairs) if pairs else float("nan")
        better = "higher is better" if higher else "lower is better"
        print(f"{key:<52} {med['ref']:>14.4g} {med['this']:>14.4g} {ratio:>10.2f}x "
              f"{paired:>7.2f}x  {unit}, {better}")  # fmt: skip


def run(main, argv: list[str] | None = None) -> None:
    """Run a benchmark's ``main(argv)``, honouring ``--json`` and ``--compare REF [--rounds N]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--compare" in argv:
        i = argv.index("--compare")
        ref = argv[i + 1]
        rest = argv[:i] + argv[i + 2 :]
        rounds = 3
        if "--rounds" in rest:
            j = rest.index("--rounds")
            rounds = int(rest[j + 1])
            rest = rest[:j] + rest[j + 2 :]
        _compare(ref, Path(sys.argv[0]).resolve(), rest, rounds)
        return
    as_json = "--json" in argv
    main([a for a in argv if a != "--json"])
    if as_json:
        print(_MARK + json.dumps(_RESULTS))
