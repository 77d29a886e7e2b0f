"""The env's settings as parts (lunar_gym.envs.settings): routing, validation, presets, packing."""

from __future__ import annotations

import dataclasses
import pickle

import gymnasium as gym
import numpy as np
import pytest

import lunar_gym  # noqa: F401
from lunar_gym.envs.settings import (
    PARTS,
    ROUTES,
    TASKS,
    Actuator,
    EnvConfig,
    Estimator,
    Start,
    Task,
    World,
)
from lunar_gym.envs.spec import PARAMS


def test_every_setting_has_one_part_a_meaning_and_a_known_kernel_field():
    names = [n for part in PARTS for n in part.names()]
    assert len(names) == len(set(names)) == len(ROUTES)
    keys = {part.key for part in PARTS}
    assert not keys & set(ROUTES)  # a part's keyword is no setting's name
    for part in PARTS:
        for f in dataclasses.fields(part):
            assert f.metadata["doc"], f.name
            kernel = f.metadata["kernel"]
            assert kernel is None or kernel in PARAMS.names, (f.name, kernel)
    for preset in TASKS.values():
        assert set(preset) <= set(ROUTES)


def test_flat_keywords_and_parts_make_the_same_config():
    flat = EnvConfig.from_kwargs({"dv_max_mps": 0.2, "dv_min_mps": 0.001, "revolutions": 3.0})
    whole = EnvConfig.from_kwargs(
        {
            "actuator": Actuator(dv_max_mps=0.2, dv_min_mps=0.001),
            "task_settings": Task(revolutions=3.0),
        }
    )
    assert flat == whole
    assert flat.dv_max_mps == flat.actuator.dv_max_mps == 0.2
    assert flat.parts == tuple(getattr(flat, p.key) for p in PARTS)
    assert EnvConfig.from_kwargs(flat.flat()) == flat
    # flat keywords (a registered id's included) are applied over a part given whole
    mixed = EnvConfig.from_kwargs({"actuator": Actuator(dv_max_mps=0.2), "dv_min_mps": 0.003})
    assert mixed.actuator == Actuator(dv_max_mps=0.2, dv_min_mps=0.003)
    assert pickle.loads(pickle.dumps(mixed)) == mixed
    with pytest.raises(AttributeError, match="no setting"):
        _ = flat.dv_maximum


def test_the_task_preset_fills_what_is_left_at_none_in_every_part():
    paper = EnvConfig.from_kwargs({"task": "paper"})
    for key, value in TASKS["paper"].items():
        assert getattr(paper, key) == value, key
    # given values win over the preset's
    assert EnvConfig.from_kwargs({"task": "paper", "dv_max_mps": 0.5}).dv_max_mps == 0.5
    assert EnvConfig(actuator=Actuator()).dv_max_mps == TASKS["learning"]["dv_max_mps"]


def test_bad_settings_fail_naming_the_setting():
    with pytest.raises(ValueError, match="an env argument must be one of .*actuator"):
        EnvConfig.from_kwargs({"speed": 3})
    with pytest.raises(ValueError, match="actuator must be a Actuator"):
        EnvConfig.from_kwargs({"actuator": {"dv_max_mps": 0.2}})
    with pytest.raises(ValueError, match="dv_pointing_error_deg"):
        Actuator(dv_pointing_error_deg=90.0)
    with pytest.raises(ValueError, match="estimate_bias"):
        Estimator(navigation=False, estimate_bias=True)
    with pytest.raises(ValueError, match="srp_error_fraction"):
        World(srp_error_fraction=0.1)
    with pytest.raises(ValueError, match="start_chi_km"):
        Start(start_chi_km=(3.0, 1.0))
    with pytest.raises(ValueError, match="observation_entries"):
        Task(observation_entries=("position", "warp_speed"))
    with pytest.raises(ValueError, match="navigation"):  # two parts: the world and the estimator
        EnvConfig(world=World(truth="ephemeris"))
    with pytest.raises(ValueError, match="filter_substeps"):  # a kind with no default
        Estimator().rk4_steps("vertical")


def test_a_part_given_whole_flies_as_its_flat_keywords():
    def run(env):
        env.reset(seed=4)
        return [env.step(np.full(3, 0.1))[0] for _ in range(3)]

    flat = gym.make("lunar_gym/L1Lyapunov-v0", dv_max_mps=0.1, initial_position_sigma_km=2.0)
    whole = gym.make("lunar_gym/L1Lyapunov-v0", actuator=Actuator(dv_max_mps=0.1),
                     start=Start(initial_position_sigma_km=2.0))  # fmt: skip
    assert flat.unwrapped.config == whole.unwrapped.config
    assert np.array_equal(run(flat), run(whole))


def test_every_kernel_constant_is_written_by_a_part():
    env = gym.make("lunar_gym/L2Halo-v0")
    sim = env.unwrapped._sim
    values = env.unwrapped.config.kernel_values(sim)
    assert set(values) == set(PARAMS.names)
    p = sim.params[0]
    assert p["dv_max"] == sim.system.from_mps(env.unwrapped.config.dv_max_mps)
    assert p["tube"] == sim.system.from_km(100.0) and p["edge_band"] == 0.05 * p["tube"]
