"""A PettingZoo ``ParallelEnv`` over one ``VecEnv`` environment: agents ``uav_0 .. uav_{N-1}``,
each observing its rows of the batched layout (views, no copy) and acting in ``Box(-1, 1, (2,))``.
The episode has a fixed length T: every agent is truncated at once after slot T (the task
ends; a grounded UAV stays an agent with an all-masked observation and a reward of 0).

``step`` is as strict as PettingZoo's own parallel envs: it takes one action per live agent and
raises ``ValueError`` naming the agent for a missing or unknown one, and for an action of the
wrong shape, a non-numeric dtype or a NaN/infinity (``VecEnv.step``'s words, before anything is
stepped). ``flat_obs=True`` gives each agent a float32 ``Box`` vector instead of the dict: its
arrays concatenated in the order of ``spaces.FLAT_KEYS`` (what ``gymnasium.spaces.flatten`` of the
dict gives)."""

import functools

import numpy as np
from pettingzoo import ParallelEnv as _ParallelEnv

from ._actions import check_actions
from ._native import VecEnv
from .spaces import FLAT_KEYS, agent_obs_space, box, flat_box


class ParallelEnv(_ParallelEnv):
    metadata = {"name": "acp_gpu_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, config=None, backend="cpu", overrides=None, flat_obs=False):
        self.env = VecEnv(config=config, num_envs=1, backend=backend, overrides=overrides, autoreset=False)
        n = self.env.num_uavs
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents = []
        self.render_mode = None
        self.flat_obs = flat_obs
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.dict_observation_space = agent_obs_space(n, self.env.num_nbr_slots, self.env.num_pois)
        self._obs_space = flat_box(self.dict_observation_space) if flat_obs else self.dict_observation_space
        self._act_space = box((2,), -1.0, 1.0)
        self._actions = np.zeros((1, n, 2), dtype=np.float32)
        self._next_seed = 0

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    def _split(self, obs):
        if self.flat_obs:
            n = self.env.num_uavs
            rows = {k: obs[k][0] for k in FLAT_KEYS}
            rows["poi_feat"] = np.broadcast_to(rows["poi_feat"], (n, *rows["poi_feat"].shape))
            flat = np.concatenate([rows[k].reshape(n, -1) for k in FLAT_KEYS], axis=1)
            return {a: flat[i] for i, a in enumerate(self.possible_agents)}
        return {
            a: {
                "self_feat": obs["self_feat"][0, i],
                "nbr_feat": obs["nbr_feat"][0, i],
                "nbr_mask": obs["nbr_mask"][0, i],
                "poi_feat": obs["poi_feat"][0],
                "poi_mask": obs["poi_mask"][0, i],
            }
            for i, a in enumerate(self.possible_agents)
        }

    def reset(self, seed=None, options=None):
        """Episode seed ``seed`` (the next one after the last when ``None``)."""
        if seed is None:
            seed = self._next_seed
        self._next_seed = seed + 1
        obs = self.env.reset(seed)
        self.agents = list(self.possible_agents)
        return self._split(obs), {a: {} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise ValueError("step after the episode ended: call reset()")
        for a in actions:
            if a not in self.agents:
                raise ValueError(f"unknown agent `{a}` (the live agents are {self.agents})")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(
                f"no action for agent{'s' if len(missing) > 1 else ''} "
                f"{', '.join(f'`{a}`' for a in missing)}: step takes one action per live agent"
            )
        # Every action checked before any is written, so a refused step changes nothing.
        checked = [check_actions(act, (2,), f"actions[{a!r}]", "(speed, heading)") for a, act in actions.items()]
        for a, act in zip(actions, checked):
            self._actions[0, self._index[a]] = act
        obs, rewards, dones, infos = self.env.step(self._actions)
        done = bool(dones[0])
        agents = self.agents
        rew = {a: float(rewards[0, self._index[a]]) for a in agents}
        info = {a: {} for a in agents}
        if done:
            ep = {k: v[0] for k, v in infos.items()}
            for a in agents:
                info[a] = {"episode": ep}
            self.agents = []
        return (
            {a: o for a, o in self._split(obs).items() if a in agents},
            rew,
            {a: False for a in agents},
            {a: done for a in agents},
            info,
        )

    def close(self):
        pass
