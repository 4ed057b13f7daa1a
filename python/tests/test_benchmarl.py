"""acp_gpu.benchmarl: a tiny BenchMARL MAPPO and IPPO experiment on the acp-gpu task, end to end (collect,
train, evaluate). Skipped, with the reason, without torch/torchrl/benchmarl
(.ci/test-torch.sh runs it)."""

import math

import pytest

from conftest import require_module


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_tiny_experiment(tmp_path, algo):
    torch = require_module("torch")
    require_module("torchrl")
    require_module("benchmarl")
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from acp_gpu.benchmarl import AcpTask

    task = AcpTask.COVERAGE.get_task({"overrides": {"env.slots": 8}})
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_collected_frames_per_batch = 16  # 2 envs x 8 slots: one episode per batch
    cfg.on_policy_minibatch_size = 8
    cfg.on_policy_n_minibatch_iters = 2
    cfg.max_n_frames = 48  # 3 iterations
    cfg.evaluation = True
    cfg.evaluation_interval = 16
    cfg.evaluation_episodes = 2
    cfg.loggers = []
    cfg.create_json = False
    cfg.render = False
    cfg.checkpoint_interval = 0
    cfg.save_folder = str(tmp_path)
    exp = Experiment(
        task=task,
        algorithm_config={"mappo": MappoConfig, "ippo": IppoConfig}[algo].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    before = [p.detach().clone() for p in exp.policy.parameters()]
    exp.run()
    # It trained: the policy's weights moved.
    assert any(not torch.equal(b, p) for b, p in zip(before, exp.policy.parameters()))
    assert exp.n_iters_performed == 3
    assert exp.total_frames == 48
    # The policy acts on the env: one evaluation rollout through BenchMARL's own policy.
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=1, device="cpu")()
    td = env.rollout(max_steps=8, policy=exp.policy)
    r = td["next", "agents", "reward"]
    assert r.shape == (2, 8, env.n_agents, 1) and all(math.isfinite(x) for x in r.flatten().tolist())
    assert td["next", "done"][:, -1].all()
