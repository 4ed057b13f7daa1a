"""acp_gpu: batched multi-UAV area-coverage environments (the T-MARL paper) from Rust.

- ``VecEnv(config=None, num_envs=512, backend="cpu", overrides=None, autoreset=True)``: E envs in
  lock-step; ``reset(seed) -> obs``, ``step(actions) -> (obs, rewards, dones, infos)``; obs is a
  dict of NumPy arrays in the layout of docs/MODEL.md.
- ``Baseline(name, env, safety=None)``: ``random``, ``acs-first``, ``f-first``, ``astar`` or a trained
  ``PATH.safetensors`` actor (behind the safety layer its checkpoint records, or as ``safety``
  says); ``Baseline(...)()`` returns the actions of the env's current state.
- ``parallel_env(...)``: a PettingZoo ``ParallelEnv`` (one env, one agent per UAV).
- ``GymEnv(...)`` / ``GymVectorEnv(...)``: Gymnasium adapters (one env / E envs, each env's
  action ``[N, 2]``, reward = the team's sum).
- ``train(config=None, overrides=None, out="runs/train", algo="ppo", envs=512, iterations=None,
  ...)``: the Rust trainer (the run ``acp-gpu train`` makes), with a ``progress`` callback per
  log line; returns a ``TrainResult`` (run directory, ``best.safetensors``, the closing table,
  ``.policy(env)``).
- ``load_actor(path)``: the trained actor as a PyTorch ``nn.Module``; ``NumpyActor`` is the same
  forward in NumPy (no torch needed).

Every env and adapter pickles (rebuilt from its config, seeds and the actions since its last
reset); the adapters take ``flat_obs=True`` for a ``Box`` observation, and refuse bad actions (a
missing or unknown agent, a wrong shape, NaN) with ``ValueError``.

docs/PYTHON.md has the details and a two-minute example.
"""

from ._native import MAX_ENVS, Baseline, VecEnv, __version__
from ._train import TrainResult, TrainRow, train
from .actor import NumpyActor, load_actor
from .safetensors import read_safetensors

OBS_KEYS = ("self_feat", "nbr_feat", "nbr_mask", "poi_feat", "poi_mask")


def parallel_env(**kwargs):
    """A PettingZoo ``ParallelEnv`` over one env (keyword arguments as ``VecEnv``'s)."""
    from .pettingzoo_env import ParallelEnv

    return ParallelEnv(**kwargs)


def __getattr__(name):
    # The Gymnasium adapters import gymnasium, an optional dependency: load them on first use.
    if name in ("GymEnv", "GymVectorEnv"):
        from . import gym_env

        return getattr(gym_env, name)
    raise AttributeError(f"module 'acp_gpu' has no attribute {name!r}")


__all__ = [
    "MAX_ENVS",
    "OBS_KEYS",
    "Baseline",
    "GymEnv",
    "GymVectorEnv",
    "NumpyActor",
    "TrainResult",
    "TrainRow",
    "VecEnv",
    "__version__",
    "load_actor",
    "parallel_env",
    "read_safetensors",
    "train",
]
