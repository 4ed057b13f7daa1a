"""A native TorchRL ``EnvBase`` over ``VecEnv`` (needs torch and torchrl; imported only by
``import acp_gpu.torchrl``, so ``acp_gpu`` itself stays torch-free).

``AcpTorchRLEnv(config=None, num_envs=64, backend="cpu", overrides=None, device="cpu",
flat_obs=False, group="agents", seed=0)``: ``batch_size = [num_envs]``; one agent group
(``group``, default ``"agents"``) of the N UAVs:

- ``(group, "observation")``: a nested TensorDict of each agent's rows, ``[E, N, ...]``:
  ``self_feat [5]``, ``nbr_feat [M, 5]``, ``nbr_mask [M]``, ``poi_feat [K, 4]`` (its env's, the
  same for the N agents: an expanded view, no copy), ``poi_mask [K]``. With ``flat_obs=True`` it
  is one float32 tensor ``[E, N, D]`` instead, each agent's arrays flattened and concatenated in
  ``spaces.FLAT_KEYS`` order (one agent of ``parallel_env(flat_obs=True)``; one copy per step),
  for learners whose models take one vector (BenchMARL's MLP).
- ``(group, "action")``: ``[E, N, 2]`` in ``[-1, 1]`` (speed, heading).
- ``(group, "reward")``: ``[E, N, 1]``, eq. 8 per UAV.
- ``done``, ``terminated``, ``truncated``: ``[E, 1]``. Episodes have a fixed length T and end
  together (lock-step), by truncation: ``terminated`` is always false.

On the CPU device the observation and reward tensors share the NumPy buffers the env returns
(``torch.from_numpy``; ``VecEnv`` allocates a fresh set every slot, so a tensor kept in a rollout
is never overwritten); the action is read without a copy when it is a contiguous float32 CPU
tensor. A reset resets every env (they always end together); reset ``r`` after ``set_seed(s)``
uses the seeds ``s + r * E + e``. ``env.vecenv`` is the underlying ``VecEnv`` (``metrics()``).
"""

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ._native import VecEnv
from .spaces import FLAT_KEYS

__all__ = ["AcpTorchRLEnv"]


def _obs_shapes(m, k):
    """Each agent's arrays (its env's ``poi_feat`` included), by key."""
    return {"self_feat": (5,), "nbr_feat": (m, 5), "nbr_mask": (m,), "poi_feat": (k, 4), "poi_mask": (k,)}


class AcpTorchRLEnv(EnvBase):
    batch_locked = True

    def __init__(
        self,
        config=None,
        num_envs=64,
        backend="cpu",
        overrides=None,
        device="cpu",
        flat_obs=False,
        group="agents",
        seed=0,
    ):
        self.vecenv = VecEnv(config=config, num_envs=num_envs, backend=backend, overrides=overrides, autoreset=False)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        v = self.vecenv
        self.num_envs, self.n_agents = v.num_envs, v.num_uavs
        self.group, self.flat_obs = group, flat_obs
        self.max_steps = v.slots
        self._shapes = _obs_shapes(v.num_nbr_slots, v.num_pois)
        self.obs_dim = sum(int(np.prod(s)) for s in self._shapes.values())
        self.group_map = {group: [f"uav_{i}" for i in range(self.n_agents)]}
        self._seed, self._round = int(seed), 0
        e, n, dev = self.num_envs, self.n_agents, self.device
        en = (e, n)
        if flat_obs:
            obs_spec = Bounded(0.0, 1.0, shape=(*en, self.obs_dim), dtype=torch.float32, device=dev)
        else:
            obs_spec = Composite(
                {k: Bounded(0.0, 1.0, shape=(*en, *s), dtype=torch.float32, device=dev) for k, s in self._shapes.items()},
                shape=en,
                device=dev,
            )
        self.observation_spec = Composite(
            {group: Composite({"observation": obs_spec}, shape=en, device=dev)}, shape=(e,), device=dev
        )
        self.action_spec = Composite(
            {group: Composite({"action": Bounded(-1.0, 1.0, shape=(*en, 2), dtype=torch.float32, device=dev)}, shape=en, device=dev)},
            shape=(e,),
            device=dev,
        )
        self.reward_spec = Composite(
            {group: Composite({"reward": Unbounded(shape=(*en, 1), dtype=torch.float32, device=dev)}, shape=en, device=dev)},
            shape=(e,),
            device=dev,
        )
        flag = Categorical(2, shape=(e, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            {"done": flag.clone(), "terminated": flag.clone(), "truncated": flag.clone()}, shape=(e,), device=dev
        )

    # -- conversions ------------------------------------------------------------------------
    def _tensor(self, a):
        return torch.from_numpy(a).to(self.device)  # no copy on the CPU device

    def _obs_td(self, obs):
        e, n = self.num_envs, self.n_agents
        if self.flat_obs:
            parts = []
            for k in FLAT_KEYS:
                a = obs[k]
                if k == "poi_feat":  # the env's, once per agent
                    a = np.broadcast_to(a[:, None], (e, n, *a.shape[1:]))
                parts.append(a.reshape(e, n, -1))
            o = self._tensor(np.concatenate(parts, axis=2))
        else:
            t = {k: self._tensor(obs[k]) for k in self._shapes}
            t["poi_feat"] = t["poi_feat"].unsqueeze(1).expand(e, n, *t["poi_feat"].shape[1:])
            o = TensorDict(t, batch_size=(e, n), device=self.device)
        return TensorDict({"observation": o}, batch_size=(e, n), device=self.device)

    def _flags(self, done):
        d = torch.full((self.num_envs, 1), bool(done), dtype=torch.bool, device=self.device)
        return {"done": d, "terminated": torch.zeros_like(d), "truncated": d.clone()}

    # -- EnvBase ----------------------------------------------------------------------------
    def _reset(self, tensordict=None, **kwargs):
        if tensordict is not None and "_reset" in tensordict.keys():
            r = tensordict.get("_reset")
            if not bool(r.all()):
                # Lock-step envs end together, so TorchRL never asks for a partial reset.
                raise ValueError("AcpTorchRLEnv resets every env at once (they end together); got a partial _reset")
        obs = self.vecenv.reset(self._seed + self._round * self.num_envs)
        self._round += 1
        return TensorDict(
            {self.group: self._obs_td(obs), **self._flags(False)}, batch_size=self.batch_size, device=self.device
        )

    def _step(self, tensordict):
        a = tensordict.get((self.group, "action"))
        a = a.detach().to("cpu", torch.float32).contiguous().numpy()
        obs, rewards, dones, _infos = self.vecenv.step(a)
        group = self._obs_td(obs)
        group.set("reward", self._tensor(rewards).unsqueeze(-1))
        return TensorDict(
            {self.group: group, **self._flags(bool(dones.all()))}, batch_size=self.batch_size, device=self.device
        )

    def _set_seed(self, seed):
        self._seed = 0 if seed is None else int(seed)
        self._round = 0
