"""A BenchMARL task over ``acp_gpu.torchrl.AcpTorchRLEnv`` (needs torch, torchrl and benchmarl;
imported only by ``import acp_gpu.benchmarl``).

BenchMARL defines an environment as a ``Task`` enum whose members become ``TaskClass`` objects
(``get_env_fun``, the specs, ``group_map``, ``max_steps``); this module follows that API:

    from acp_gpu.benchmarl import AcpTask
    task = AcpTask.COVERAGE.get_task({"overrides": {"env.slots": 64}})
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), ...).run()

Config keys (all optional): ``config`` (a TOML file, ``None`` = the defaults, as ``VecEnv``'s),
``overrides`` (``{"env.num_uavs": 8}``), ``backend`` (``cpu``/``gpu``/``auto``). One group,
``agents`` (the N UAVs), continuous actions ``[2]`` in ``[-1, 1]``, the flat per-agent
observation (``flat_obs=True``: BenchMARL's models take one vector per agent), no global state
(MAPPO's critic sees the agents' observations together), truncation after slot T.
``get_env_fun`` ignores ``continuous_actions`` (always continuous: ``supports_discrete_actions``
is false, so BenchMARL never asks for discrete ones) and builds one batched env of ``num_envs``.
"""

from typing import Any, Dict, Optional

from benchmarl.environments.common import Task, TaskClass

from .torchrl import AcpTorchRLEnv

__all__ = ["AcpTask", "AcpTaskClass", "DEFAULT_CONFIG"]

DEFAULT_CONFIG: Dict[str, Any] = {"config": None, "overrides": {}, "backend": "cpu"}


class AcpTaskClass(TaskClass):
    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        cfg = {**DEFAULT_CONFIG, **self.config}
        unknown = set(cfg) - set(DEFAULT_CONFIG)
        if unknown:
            raise ValueError(f"acp_gpu task: unknown config keys {sorted(unknown)} (expected {sorted(DEFAULT_CONFIG)})")

        def make():
            return AcpTorchRLEnv(
                config=cfg["config"],
                num_envs=num_envs,
                backend=cfg["backend"],
                overrides=dict(cfg["overrides"] or {}),
                device=device,
                flat_obs=True,
                seed=0 if seed is None else seed,
            )

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env) -> int:
        return env.max_steps

    def has_render(self, env) -> bool:
        return False

    def group_map(self, env):
        return env.group_map

    # BenchMARL wants the specs without the env batch dimension ([N, ...], not [E, N, ...]).
    def observation_spec(self, env):
        return env.full_observation_spec_unbatched.clone()

    def info_spec(self, env):
        return None

    def state_spec(self, env):
        return None

    def action_spec(self, env):
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env):
        return None

    @staticmethod
    def env_name() -> str:
        return "acp_gpu"


class AcpTask(Task):
    """The acp-gpu coverage task (the scenario of ``config`` and ``overrides``)."""

    COVERAGE = None

    @staticmethod
    def associated_class():
        return AcpTaskClass

    def get_from_yaml(self, path: Optional[str] = None) -> TaskClass:
        # BenchMARL reads a task's defaults from its own conf folder; ours live here (or in `path`).
        if path is None:
            return self.get_task(config=dict(DEFAULT_CONFIG))
        from benchmarl.utils import _read_yaml_config

        return self.get_task(config=_read_yaml_config(path))
