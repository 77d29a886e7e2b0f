"""Policies by name: the one place where a policy spec becomes a policy.

The command line, the trainer (a residual policy's base) and evaluation all build policies here:

``zero``
    no impulse (:class:`controllers.base.ZeroPolicy`);
``nmpc:STRATEGY`` or ``STRATEGY``
    the NMPC with that strategy (:data:`controllers.nmpc.STRATEGIES`), keyword arguments of
    :class:`controllers.nmpc.FamilyNMPC` passed on;
``xac`` or ``xac,KEY=VALUE,...``
    x-axis-crossing control as flown (:class:`controllers.xac.XAxisCrossingControl`, its keyword
    arguments), the station-keeping method flown on NRHOs (envs with ``reference="baseline"``);
``xac_fit`` or ``xac_fit,KEY=VALUE,...``
    the crossings fit that preceded it (:class:`controllers.xac.XAxisCrossingFit`), kept for the
    CR3BP families and GatewayNRHO-v0's published figures;
``floquet`` or ``floquet,KEY=VALUE,...``
    Floquet-mode control (:class:`controllers.floquet.FloquetControl`, its keyword arguments:
    ``floquet,deadband_mps=0.05``), the classical fuel-minimal station keeping;
``baseline`` or ``baseline,KEY=VALUE,...``
    the NMPC keeping the spacecraft near the ephemeris world's baseline
    (:class:`controllers.baseline_nmpc.BaselineNMPC`, its keyword arguments; envs with
    ``reference="baseline"``, such as ``GatewayNRHO-v0``);
``pretrained`` / ``pretrained:residual``
    the policy shipped for the env (:func:`controllers.learned.shipped_file`): the best one
    trained from scratch, or the best residual one (a correction of the NMPC or of Floquet-mode
    control, as its manifest entry says), with the observation it was trained on (the Floquet
    entries, the last frames: :func:`controllers.learned.compose`);
``PATH.npz``
    a network saved by the trainer or by distillation (:class:`controllers.learned.NetworkPolicy`);
``PATH.zip``
    a Stable-Baselines3 checkpoint with the normaliser saved beside it
    (:class:`controllers.learned.SB3Policy`, the ``rl`` extra).

A residual network or checkpoint names its base policy; it is built here and the two are composed
(:class:`controllers.residual.ResidualPolicy`).

A new controller is a class in ``controllers/`` made as ``cls(env, **kwargs)`` and one entry of
:data:`NAMED`; the command line (``--controller``, ``--policy``) reads the names from here
(:func:`controller_names`, :func:`policy_forms`), when it builds its parser.
"""

from __future__ import annotations

from pathlib import Path

from controllers import learned
from controllers.base import ZeroPolicy
from controllers.nmpc import STRATEGIES, FamilyNMPC  # (CasADi: imported when an NMPC is built)
from lunar_gym.validation import ParameterError, parse_value

__all__ = ["make_policy", "controller_names", "policy_forms", "NAMED", "STRATEGIES"]

#: The policies made from their keyword arguments alone (``NAME,KEY=VALUE,...``): module, class,
#: imported when first made.
NAMED = {"xac": ("controllers.xac", "XAxisCrossingControl"),
         "xac_fit": ("controllers.xac", "XAxisCrossingFit"),
         "floquet": ("controllers.floquet", "FloquetControl"),
         "baseline": ("controllers.baseline_nmpc", "BaselineNMPC")}  # fmt: skip


def controller_names() -> tuple[str, ...]:
    """The controllers by name, in the command line's order: the NMPC's strategies
    (:data:`controllers.nmpc.STRATEGIES`), ``zero``, then those of :data:`NAMED`."""
    return (*STRATEGIES, "zero", *NAMED)


def policy_forms() -> str:
    """The forms of a policy spec, as error messages and the command line's help list them."""
    return (
        f"zero, nmpc:STRATEGY, {', '.join(NAMED)}, pretrained, pretrained:residual, PATH.npz or "
        "PATH.zip"
    )


def make_policy(spec: str, env, **nmpc):
    """The policy ``spec`` names, for ``env`` (see the module docstring); ``nmpc`` are keyword
    arguments of :class:`controllers.nmpc.FamilyNMPC` for the NMPC specs (None: its default)."""
    if not isinstance(spec, str) or not spec:
        raise ParameterError("policy", spec, policy_forms())
    if spec == "zero":
        return ZeroPolicy()
    strategy, *options = spec.removeprefix("nmpc:").split(",")
    if strategy in STRATEGIES:
        kwargs = {k: v for k, v in nmpc.items() if v is not None}
        kwargs.update(_options(spec, options, "nmpc:STRATEGY,KEY=VALUE,..."))
        return FamilyNMPC(env, strategy=strategy, **kwargs)
    if strategy in NAMED and not spec.startswith("nmpc:"):
        import importlib

        given = sorted(k for k, v in nmpc.items() if v is not None)
        if given:
            raise ParameterError("NMPC settings", given, f"none with the {strategy} policy")
        module, name = NAMED[strategy]
        cls = getattr(importlib.import_module(module), name)
        return cls(env, **_options(spec, options, f"{strategy},KEY=VALUE,..."))
    if spec.startswith("nmpc:"):
        raise ParameterError("policy", spec, "nmpc: followed by one of " + ", ".join(STRATEGIES))
    path = Path(spec)
    if spec in ("pretrained", "pretrained:residual"):
        path = learned.shipped_file(env, "residual" if spec.endswith("residual") else "scratch")
    if path.suffix == ".npz":
        policy, residual = learned.read_network(path, env)
        base = make_policy(residual["base"], env) if residual else None
        observation = policy.network.metadata.get("observation")
        return learned.compose(policy, env, residual, observation, base)
    if path.suffix == ".zip":
        residual = learned.residual_of(path) if path.exists() else None
        base = make_policy(residual["base"], env) if residual else None
        return learned.SB3Policy(path, env, base)
    raise ParameterError("policy", spec, policy_forms())


def _options(spec: str, items, form: str) -> dict:
    """``KEY=VALUE`` items of a spec as keyword arguments (values read as JSON, else as a Python
    literal, else as text: :func:`lunar_gym.validation.parse_value`)."""
    kwargs = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not (sep and key):
            raise ParameterError("policy", spec, f"{form} ({policy_forms()})")
        kwargs[key] = parse_value(text)
    return kwargs
