"""The PyTorch module behind ``acp_gpu.load_actor`` (imported only when torch is present).
Module names mirror the checkpoint's tensor names (docs/MODEL.md), so ``load_state_dict``
checks every name and shape."""

import math

import torch
from torch import nn


class _Attention(nn.Module):
    def __init__(self, d_in, d_model, heads):
        super().__init__()
        self.heads = heads
        self.k = nn.Linear(d_in, d_model)
        self.v = nn.Linear(d_in, d_model)
        self.o = nn.Linear(d_model, d_model)

    def forward(self, q, x, m):
        b, j, _ = x.shape
        d = q.shape[-1]
        dh = d // self.heads
        k = self.k(x).view(b, j, self.heads, dh)
        v = self.v(x).view(b, j, self.heads, dh)
        scores = (k * q.view(b, 1, self.heads, dh)).sum(-1) / math.sqrt(dh)  # [B, J, H]
        valid = (m > 0.5).unsqueeze(-1)
        scores = scores.masked_fill(~valid, float("-inf"))
        any_valid = valid.any(dim=1)  # [B, 1]
        # Rows with no valid entity would be NaN after the softmax: give them zeros instead.
        a = torch.softmax(scores.masked_fill(~any_valid.unsqueeze(1), 0.0), dim=1) * valid
        o = (a.unsqueeze(-1) * v).sum(dim=1).reshape(b, d)
        return torch.where(any_valid, self.o(o), torch.zeros_like(o))


class _Encoder(nn.Module):
    def __init__(self, d_model, heads):
        super().__init__()
        self.q = nn.Linear(5, d_model)
        self.add_module("self", nn.Linear(5, d_model))
        self.uav = _Attention(5, d_model, heads)
        self.poi = _Attention(4, d_model, heads)

    def forward(self, s, u, mu, e, mp):
        q = self.q(s)
        zs = getattr(self, "self")(s)
        return torch.relu(torch.cat([zs, self.uav(q, u, mu), self.poi(q, e, mp)], dim=-1))


class _MlpEncoder(nn.Module):
    def __init__(self, d_in, hidden):
        super().__init__()
        self.fc = nn.Linear(d_in, hidden)

    def forward(self, s, u, mu, e, mp):
        b = s.shape[0]
        x = torch.cat([s, (u * mu.unsqueeze(-1)).reshape(b, -1), (e * mp.unsqueeze(-1)).reshape(b, -1)], dim=-1)
        return torch.relu(self.fc(x))


class Actor(nn.Module):
    """``forward(obs) -> actions [..., 2]`` in ``[-1, 1]`` (the mean action)."""

    def __init__(self, cfg):
        super().__init__()
        self.n_uavs = cfg["n_uavs"]
        d, hidden = cfg["d_model"], cfg["hidden"]
        m = max(self.n_uavs - 1, 1)
        if cfg["arch"] == "transformer":
            self.enc = _Encoder(d, cfg["heads"])
            z = 3 * d
        else:
            self.enc = _MlpEncoder(5 + 5 * m + 4 * cfg["pois"], hidden)
            z = hidden
        self.fc1 = nn.Linear(z, hidden)
        self.fc2 = nn.Linear(hidden, 2)
        if cfg.get("log_std"):
            self.log_std = nn.Parameter(torch.zeros(2))

    def forward(self, obs):
        t = {k: torch.as_tensor(obs[k], dtype=self.fc1.weight.dtype) for k in obs if k in _KEYS}
        s = t["self_feat"]
        lead = s.shape[:-1]
        s = s.reshape(-1, 5)
        b = s.shape[0]
        u = t["nbr_feat"].reshape(b, -1, 5)
        mu = t["nbr_mask"].reshape(b, -1)
        mp = t["poi_mask"].reshape(b, -1)
        e = t["poi_feat"].reshape(-1, mp.shape[1], 4).repeat_interleave(self.n_uavs, dim=0)
        h = torch.relu(self.fc1(self.enc(s, u, mu, e, mp)))
        return torch.tanh(self.fc2(h)).reshape(*lead, 2)


_KEYS = ("self_feat", "nbr_feat", "nbr_mask", "poi_feat", "poi_mask")


def build(cfg):
    return Actor(cfg)
