"""acp_gpu.torchrl: the native TorchRL EnvBase over VecEnv passes TorchRL's own spec check and
runs a rollout (dict and flat observations); observations share the env's NumPy buffers.
Skipped, with the reason, without torch/torchrl (.ci/test-torch.sh runs it)."""

import numpy as np
import pytest

import acp_gpu
from conftest import require_module

SMALL = {"env.slots": 8}


@pytest.mark.parametrize("flat_obs", [False, True])
def test_check_env_specs_and_rollout(flat_obs):
    torch = require_module("torch")
    require_module("torchrl")
    from torchrl.envs.utils import check_env_specs

    from acp_gpu.torchrl import AcpTorchRLEnv

    env = AcpTorchRLEnv(num_envs=3, overrides=SMALL, flat_obs=flat_obs)
    assert env.batch_size == torch.Size([3])
    check_env_specs(env)
    env.set_seed(5)
    td = env.rollout(max_steps=20, break_when_any_done=False)
    n, m, k = env.n_agents, env.vecenv.num_nbr_slots, env.vecenv.num_pois
    assert td.batch_size == torch.Size([3, 20])
    assert td["agents", "action"].shape == (3, 20, n, 2)
    assert td["next", "agents", "reward"].shape == (3, 20, n, 1)
    done = td["next", "done"]
    assert done.shape == (3, 20, 1)
    # Episodes of 8 slots, all envs together: done after slots 8 and 16, truncated, never terminated.
    want = torch.zeros(20, dtype=torch.bool)
    want[[7, 15]] = True
    assert torch.equal(done[:, :, 0], want.expand(3, 20))
    assert torch.equal(td["next", "truncated"], done) and not td["next", "terminated"].any()
    obs = td["agents", "observation"]
    if flat_obs:
        assert obs.shape == (3, 20, n, env.obs_dim) == (3, 20, n, m * 5 + m + k * 4 + k + 5)
    else:
        assert obs["poi_mask"].shape == (3, 20, n, k) and obs["nbr_feat"].shape == (3, 20, n, m, 5)
        assert obs["poi_feat"].shape == (3, 20, n, k, 4)
        assert torch.equal(obs["poi_feat"][:, :, 0], obs["poi_feat"][:, :, n - 1])
    assert torch.isfinite(td["next", "agents", "reward"]).all()


def test_matches_vecenv_and_shares_its_buffers():
    torch = require_module("torch")
    require_module("torchrl")
    from acp_gpu.torchrl import AcpTorchRLEnv

    env = AcpTorchRLEnv(num_envs=2, overrides=SMALL)
    env.set_seed(3)
    td = env.reset()
    ref = acp_gpu.VecEnv(num_envs=2, overrides=SMALL, autoreset=False)
    obs = ref.reset(3)
    got = td["agents", "observation"]
    for k in ("self_feat", "nbr_feat", "nbr_mask", "poi_mask"):
        assert np.array_equal(got[k].numpy(), obs[k]), k
    assert np.array_equal(got["poi_feat"][:, 0].numpy(), obs["poi_feat"])
    # No copy: the tensor is a view of the NumPy array VecEnv returned; poi_feat an expanded view.
    assert got["poi_feat"].stride()[1] == 0
    a = torch.rand(2, env.n_agents, 2) * 2 - 1
    td["agents", "action"] = a
    out = env.step(td)["next"]
    obs, rew, _, _ = ref.step(a.numpy())
    assert np.array_equal(out["agents", "reward"][..., 0].numpy(), rew)
    assert np.array_equal(out["agents", "observation", "poi_mask"].numpy(), obs["poi_mask"])


def test_the_package_imports_without_torch_and_the_module_lazily():
    # acp_gpu itself never imports torch or torchrl; only `import acp_gpu.torchrl` does.
    import subprocess
    import sys

    code = "import sys, acp_gpu; acp_gpu.VecEnv(num_envs=1); print('torch' in sys.modules, 'torchrl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
