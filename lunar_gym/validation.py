"""Argument checks at the boundary: one implementation for every object and the command line.

Every public constructor and function that takes a number, a flag, a choice or an array from a
person checks it here, so that bad input fails at once with a message naming the parameter, the
value and what is allowed. The error is a :class:`ParameterError` (a ``ValueError``) that carries
the parameter's name: the command line renames it to the user's flag (``np_`` becomes ``--np``)
with :meth:`ParameterError.renamed`, so its messages speak of what the user typed.
"""

from __future__ import annotations

import ast
import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

__all__ = [
    "ParameterError",
    "check_number",
    "check_integer",
    "check_flag",
    "check_choice",
    "check_array",
    "check_output_dir",
    "parse_value",
]


class ParameterError(ValueError):
    """A bad value for a named parameter: ``"{name} must be {allowed}, got {value!r}"``.

    Attributes
    ----------
    parameter : str
        The parameter's name, as the function that raised it calls it.
    value : object
        The value given.
    allowed : str
        What is allowed, as a phrase ("an integer >= 1").
    """

    def __init__(self, parameter: str, value, allowed: str, detail: str = "", got: str = ""):
        self.parameter, self.value, self.allowed = parameter, value, allowed
        shown = value.item() if isinstance(value, np.generic) else value
        self.detail, self.got = detail, got or repr(shown)
        super().__init__(self._text(parameter))

    def _text(self, name: str) -> str:
        text = f"{name} must be {self.allowed}, got {self.got}"
        return f"{text} ({self.detail})" if self.detail else text

    def renamed(self, name: str) -> ParameterError:
        """The same error, naming the parameter ``name`` (e.g. a command-line flag)."""
        return ParameterError(name, self.value, self.allowed, self.detail, self.got)


def _bounds_phrase(lo, hi, lo_open: bool, hi_open: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts)


def check_number(
    value, name: str, lo: float | None = None, hi: float | None = None, *,
    lo_open: bool = False, hi_open: bool = False,
) -> float:  # fmt: skip
    """``value`` as a finite float within the bounds (None: unbounded), or a :class:`ParameterError`.

    ``lo_open`` / ``hi_open`` make the bound strict (``> lo``, ``< hi``). Booleans are not numbers.
    """
    bounds = _bounds_phrase(lo, hi, lo_open, hi_open)
    allowed = "a finite number" + (f" {bounds}" if bounds else "")
    if isinstance(value, (bool, np.bool_)):
        raise ParameterError(name, value, allowed)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, allowed) from None
    ok = math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        raise ParameterError(name, value, allowed)
    return v


def check_integer(value, name: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within [lo, hi] (None: unbounded), or a :class:`ParameterError`.

    Booleans and floats are refused, even when they hold a whole number.
    """
    bounds = _bounds_phrase(lo, hi, False, False)
    allowed = "an integer" + (f" {bounds}" if bounds else "")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ParameterError(name, value, allowed)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ParameterError(name, value, allowed)
    return int(value)


def check_flag(value, name: str) -> bool:
    """``value`` as a bool (True, False or a numpy bool), or a :class:`ParameterError`."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(name, value, "True or False")
    return bool(value)


def check_choice(value, name: str, choices: Iterable):
    """``value`` if it is one of ``choices``, else a :class:`ParameterError` listing them."""
    options = tuple(choices)
    try:
        ok = value in options
    except TypeError:  # an unhashable value compared with hashable options
        ok = False
    if not ok:
        raise ParameterError(name, value, "one of " + ", ".join(repr(c) for c in options))
    return value


def check_array(value, name: str, shape: tuple | None = None, finite: bool = True) -> np.ndarray:
    """``value`` as a C-contiguous float64 array, of ``shape`` if given (-1 for any length).

    Raises a :class:`ParameterError` naming the first non-finite row when ``finite``.
    """
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "an array of numbers") from None
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    if shape is not None:
        ok = a.ndim == len(shape) and all(
            w in (-1, s) for w, s in zip(shape, a.shape, strict=False)
        )
        if not ok:
            want = "(" + ", ".join("N" if w == -1 else str(w) for w in shape) + ")"
            raise ParameterError(name, a, f"an array of shape {want}", got=f"shape {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        rows = np.flatnonzero(~np.isfinite(a.reshape(a.shape[0] if a.ndim else 1, -1)).all(axis=1))
        raise ParameterError(
            name, a, "finite", got=f"non-finite values in row(s) {rows[:5].tolist()}"
        )
    return a


def check_output_dir(value, name: str) -> Path:
    """A folder to write into: ``value`` as a Path that is a directory or does not exist yet."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise ParameterError(name, str(value), "a folder (it is an existing file)")
    return path


def parse_value(text: str):
    """``text`` read as JSON, else as a Python literal, else ``text`` itself.

    How the command line reads the values of ``KEY=VALUE`` arguments (``--env-arg``,
    ``--algo-arg``, a policy spec's options): ``false`` and ``False``, ``null`` and ``None``,
    ``[1, 2]`` and ``(1, 2)`` all mean what they say. The literal is read by
    :func:`ast.literal_eval`, which evaluates no code (names, calls and operators other than a
    number's sign and a complex number's ``+`` are refused), so ``fast`` stays the text ``"fast"``.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    try:
        return ast.literal_eval(text)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return text
