"""BenchMARL's MAPPO (its default hyperparameters, MLP actor and critic) on configs/ci-small.toml
for a given env-steps budget, then a held-out evaluation of its deterministic policy beside the
Rust PPO's best.safetensors and the baselines, on the same seeds (VecEnv reset(seed): env e plays
seed + e)."""
import sys, time, json
import numpy as np, torch
from torchrl.envs.utils import ExplorationType, set_exploration_type
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
import acp_gpu
from acp_gpu.benchmarl import AcpTask
from acp_gpu.torchrl import AcpTorchRLEnv

CFG = "configs/ci-small.toml"
budget, rust_best, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
EVAL_SEED, EVAL_EPS = 5_000_000, 64  # held out: the trainer picks its best on seeds from 1 000 000
torch.manual_seed(0)
task = AcpTask.COVERAGE.get_task({"config": CFG})
c = ExperimentConfig.get_from_yaml()
c.sampling_device = c.train_device = c.buffer_device = "cpu"
c.loggers, c.create_json, c.render, c.checkpoint_interval = [], False, False, 0
c.on_policy_n_envs_per_worker = 64
c.on_policy_collected_frames_per_batch = 1024  # as acp-gpu train --envs 64 (16 slots x 64 envs)
c.max_n_frames = budget
c.evaluation = False
c.on_policy_n_minibatch_iters = int(sys.argv[4]) if len(sys.argv) > 4 else c.on_policy_n_minibatch_iters
c.save_folder = out
exp = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
                 critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=c)
t0 = time.time()
exp.run()
train_s = time.time() - t0
print(f"benchmarl mappo: {exp.total_frames} env-steps, {exp.n_iters_performed} iterations, {train_s:.1f} s, {exp.total_frames / train_s:.0f} env-steps/s")

def summary(infos):
    return {k: float(np.mean(infos[k])) for k in ("acs", "fairness")} | {"failed": float(np.mean(infos["failed"])) if "failed" in infos else None}

rows = {}
torch.save(exp.policy.state_dict(), f"{out}/policy.pt")
env = AcpTorchRLEnv(CFG, num_envs=EVAL_EPS, seed=EVAL_SEED, flat_obs=True)  # the task's layout
with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
    env.rollout(max_steps=env.max_steps, policy=exp.policy)
rows["benchmarl-mappo"] = summary(env.vecenv.metrics())
for name in (rust_best, "acs-first", "f-first", "random"):
    v = acp_gpu.VecEnv(CFG, num_envs=EVAL_EPS, autoreset=False)
    v.reset(EVAL_SEED)
    p = acp_gpu.Baseline(name, v)
    for _ in range(v.slots):
        _, _, _, infos = v.step(p())
    rows["acp-gpu-ppo" if name == rust_best else name] = summary(v.metrics())
print(json.dumps(rows, indent=1))
