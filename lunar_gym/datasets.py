"""Datasets of policy rollouts in Minari's format, for behaviour cloning and offline RL (the
``data`` extra: minari with h5py).

The NMPC is the expensive part of the package (a solve of about a millisecond per decision, and a C
compiler for its generated solver); its rollouts, written once as a Minari dataset, let a user
clone it or learn offline without CasADi. :func:`write_dataset` flies a policy through the env
(with :func:`lunar_gym.rollout.rollout`, the one closed loop) for one episode per seed, recording at every step the observation, the action, the reward,
``terminated`` and ``truncated``, and the infos of :data:`INFO_KEYS` (the truth, the estimate and
its covariance, the nearest family point, the distances to the family, the impulse, the time),
then writes the dataset under ``out`` (Minari's datasets folder, ``MINARI_DATASETS_PATH``; its
default ``~/.minari/datasets``) as ``out/<dataset id>``. ``minari.load_dataset(id)`` (with
``MINARI_DATASETS_PATH`` set to that folder) or :func:`load_dataset` with the path reads it
back; its env spec recreates the env (``dataset.recover_environment()``), its ``algorithm_name``
is the policy's spec. Each episode holds one observation more than it has actions (the reset's).
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

__all__ = ["INFO_KEYS", "dataset_id", "write_dataset", "load_dataset"]

#: The infos recorded at every step (and at the reset): numbers and arrays of fixed shape, in the
#: units their names say (states nondimensional; see the env manual's Info section). The text
#: ``termination`` is left out (``terminations`` and ``truncations`` say how an episode ended).
INFO_KEYS = (
    "true_state", "estimate", "covariance", "chi", "nu", "distance_km", "position_distance_km",
    "velocity_distance_mps", "dv_mps", "dv_total_mps", "time_days", "nees", "nis",
)  # fmt: skip


def _minari():
    try:
        import minari
    except ImportError:
        raise RuntimeError(
            "datasets need the data extra (minari, h5py): pip install 'lunar-gym[data]'"
        ) from None
    return minari


def dataset_id(env_id: str, policy: str, version: int = 0) -> str:
    """The default id of a dataset of ``policy`` (a spec) flown in ``env_id``:
    ``lunar_gym/<env name>/<policy>-v<version>`` (``lunar_gym/L2Halo/nmpc_fixed_chi-v0``), the
    policy's characters other than letters, digits and ``_`` replaced by ``_``."""
    name = env_id.rsplit("/", 1)[-1]
    name = re.sub(r"-v\d+$", "", name)
    return f"lunar_gym/{name}/{re.sub(r'[^A-Za-z0-9_]+', '_', policy).strip('_')}-v{int(version)}"


@contextlib.contextmanager
def _datasets_path(out):
    """Minari's datasets folder set to ``out`` (when given) for the block."""
    if out is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = os.fspath(Path(out).resolve())
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def write_dataset(env, policy, seeds, name: str, out=None, algorithm: str = "",
                  description: str | None = None):  # fmt: skip
    """Fly ``policy`` in ``env`` (a single env made by ``gym.make``) once per seed of ``seeds`` and
    write the episodes as the Minari dataset ``name`` (see :func:`dataset_id`) into the folder
    ``out`` (default: Minari's). ``algorithm``: the policy's spec, stored as the dataset's
    ``algorithm_name``. Returns the ``minari.MinariDataset``; a dataset of that name already there
    is an error (Minari's).

    The episodes are recorded by a wrapper and handed to ``minari.create_dataset_from_buffers``
    whole, rather than stepped through Minari's ``DataCollector``, which needs jax (its ``create``
    extra, about 100 MB) to append a step."""
    minari = _minari()
    from lunar_gym.rollout import rollout

    recorder = _Recorder(env)
    seeds = [int(s) for s in seeds]
    for seed in seeds:
        rollout(recorder, policy, seed=seed)
    if description is None:
        description = (f"{algorithm or 'a policy'} flown in {env.spec.id} (arguments "
                       f"{env.spec.kwargs}), one episode per seed of {seeds[0]}..{seeds[-1]}; "
                       f"infos: {', '.join(INFO_KEYS)}")  # fmt: skip
    with _datasets_path(out), warnings.catch_warnings():
        # no code permalink or e-mail is invented for a user's dataset
        warnings.filterwarnings("ignore", r"`(code_permalink|author_email)` is set to None")
        return minari.create_dataset_from_buffers(
            name, recorder.buffers(), env=env, eval_env=env.spec,
            algorithm_name=algorithm or None, author="lunar_gym developers",
            description=description, data_format="hdf5",
        )  # fmt: skip


class _Recorder(gym.Wrapper):
    """Records each episode flown through it: the observations (the reset's first), actions,
    rewards, ends and the infos of :data:`INFO_KEYS`, as Minari's episode buffers."""

    def __init__(self, env):
        super().__init__(env)
        self.episodes: list[dict] = []

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.episodes.append({"seed": seed, "observations": [obs], "actions": [], "rewards": [],
                              "terminations": [], "truncations": [], "infos": [_kept(info)]})  # fmt: skip
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        e = self.episodes[-1]
        e["observations"].append(obs)
        e["actions"].append(np.asarray(action, dtype=self.action_space.dtype))
        e["rewards"].append(float(reward))
        e["terminations"].append(bool(terminated))
        e["truncations"].append(bool(truncated))
        e["infos"].append(_kept(info))
        return obs, reward, terminated, truncated, info

    def buffers(self) -> list:
        """The episodes as ``minari.data_collector.EpisodeBuffer`` s, ids from 0."""
        from minari.data_collector import EpisodeBuffer

        return [
            EpisodeBuffer(
                id=i, seed=e["seed"], observations=np.stack(e["observations"]),
                actions=np.stack(e["actions"]), rewards=e["rewards"],
                terminations=e["terminations"], truncations=e["truncations"],
                infos={k: np.stack([d[k] for d in e["infos"]]) for k in e["infos"][0]},
            )
            for i, e in enumerate(self.episodes)
        ]  # fmt: skip


def _kept(info: dict) -> dict:
    return {k: np.asarray(info[k]) for k in INFO_KEYS if k in info}


def load_dataset(dataset):
    """The Minari dataset ``dataset``: an id in Minari's datasets folder, or the path of a
    dataset's folder (the one holding its ``data``, e.g. ``OUT/lunar_gym/L2Halo/zero-v0``)."""
    minari = _minari()
    path = Path(dataset)
    if (path / "data").is_dir():
        return minari.MinariDataset(path / "data")
    return minari.load_dataset(str(dataset))
