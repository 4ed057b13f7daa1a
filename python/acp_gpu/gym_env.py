"""Gymnasium adapters. Each env is one Gymnasium env whose action is the team's ``[N, 2]`` in
``[-1, 1]`` and whose reward is the team's sum of the eq. 8 rewards (per-UAV rewards in
``info["agent_rewards"]``); observations are the docs/MODEL.md arrays of that env (``[N, ...]``,
``poi_feat [K, 4]``). Episodes have a fixed length T, so they end by truncation.

- ``GymEnv``: one env, a ``gymnasium.Env`` (passes ``gymnasium.utils.env_checker.check_env``).
- ``GymVectorEnv``: E envs, a ``gymnasium.vector.VectorEnv`` with same-step autoreset: the
  observation returned with the last slot is the next episode's first, the terminal one is in
  ``infos["final_obs"]`` (all envs end together, lock-step).

Actions of the wrong shape, a non-numeric dtype or with a NaN/infinity raise ``ValueError`` in
``VecEnv.step``'s words before anything is stepped (any integer or float dtype is converted to
float32). ``flat_obs=True`` makes the observation a float32 ``Box`` (``[D]``; ``[E, D]`` for the
vector env): the dict's arrays, each flattened, concatenated in ``spaces.FLAT_KEYS`` order, which
is ``gymnasium.spaces.flatten(dict_observation_space, obs)`` (one copy per step).
"""

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from ._actions import check_actions
from ._native import VecEnv
from .spaces import FLAT_KEYS, box, env_obs_space, flat_box

try:
    from gymnasium.vector import AutoresetMode

    _SAME_STEP = {"autoreset_mode": AutoresetMode.SAME_STEP}
except ImportError:  # gymnasium < 1.1
    _SAME_STEP = {}


def _flat(obs, envs):
    """``[E, D]``: each env's arrays flattened and concatenated in ``FLAT_KEYS`` order."""
    return np.concatenate([obs[k].reshape(envs, -1) for k in FLAT_KEYS], axis=1)


class GymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, config=None, backend="cpu", overrides=None, flat_obs=False):
        self.env = VecEnv(config=config, num_envs=1, backend=backend, overrides=overrides, autoreset=False)
        n, m, k = self.env.num_uavs, self.env.num_nbr_slots, self.env.num_pois
        self.flat_obs = flat_obs
        self.dict_observation_space = env_obs_space(n, m, k)
        self.observation_space = flat_box(self.dict_observation_space) if flat_obs else self.dict_observation_space
        self.action_space = box((n, 2), -1.0, 1.0)
        self._next_seed = 0

    def _one(self, obs):
        if self.flat_obs:
            return _flat(obs, 1)[0]
        return {k: v[0] for k, v in obs.items()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = self._next_seed
        self._next_seed = seed + 1
        return self._one(self.env.reset(seed)), {}

    def step(self, action):
        n = self.env.num_uavs
        a = check_actions(action, (n, 2), "action", "[num_uavs, 2]")
        obs, rewards, dones, infos = self.env.step(a[None])
        info = {k: v[0] for k, v in infos.items()}
        info["agent_rewards"] = rewards[0]
        return self._one(obs), float(rewards[0].sum()), False, bool(dones[0]), info


class GymVectorEnv(gym.vector.VectorEnv):
    metadata = {"render_modes": [], **_SAME_STEP}

    def __init__(self, config=None, num_envs=512, backend="cpu", overrides=None, flat_obs=False):
        self.env = VecEnv(config=config, num_envs=num_envs, backend=backend, overrides=overrides, autoreset=True)
        n, m, k = self.env.num_uavs, self.env.num_nbr_slots, self.env.num_pois
        self.num_envs = num_envs
        self.flat_obs = flat_obs
        self.dict_observation_space = env_obs_space(n, m, k)
        self.single_observation_space = flat_box(self.dict_observation_space) if flat_obs else self.dict_observation_space
        self.single_action_space = box((n, 2), -1.0, 1.0)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self._next_seed = 0

    def reset(self, *, seed=None, options=None):
        """Env ``e`` starts from episode seed ``seed + e`` (``seed`` may be an int or a list
        whose first element is used, as the envs' seeds are consecutive)."""
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        if seed is None:
            seed = self._next_seed
        self._next_seed = seed + self.num_envs
        return self._obs(self.env.reset(seed)), {}

    def _obs(self, obs):
        return _flat(obs, self.num_envs) if self.flat_obs else obs

    def step(self, actions):
        shape = (self.num_envs, self.env.num_uavs, 2)
        obs, rewards, dones, infos = self.env.step(check_actions(actions, shape))
        obs = self._obs(obs)
        infos = dict(infos)
        if self.flat_obs and "final_obs" in infos:
            infos["final_obs"] = _flat(infos["final_obs"], self.num_envs)
        infos["agent_rewards"] = rewards
        if dones.any():
            infos["_final_obs"] = dones.copy()
            infos["final_info"] = {k: v for k, v in infos.items() if k not in ("final_obs", "_final_obs")}
            infos["_final_info"] = dones.copy()
        term = np.zeros(self.num_envs, dtype=bool)
        return obs, rewards.sum(axis=1), term, dones, infos
