"""The T-MARL actor of an ``acp-gpu`` checkpoint in Python: ``load_actor`` (a PyTorch
``nn.Module``, torch optional) and ``NumpyActor`` (the same forward in NumPy, float64).

Both follow docs/MODEL.md, "Networks", tensor names included (``actor.enc.q.weight``, ...):
a linear is ``y = x W^T + b``; per entity type (uav, poi) a masked multi-head attention whose
output is exactly 0 when no entity is valid; ``z = ReLU(concat(self, att_uav, att_poi))``;
``a = tanh(fc2(ReLU(fc1(z))))``. Observations may come in ``VecEnv``'s layout (``[E, N, ...]``,
``poi_feat [E, K, 4]``) or the flat one of ``nn dump`` (``[B, ...]``, ``poi_feat [B/N, K, 4]``);
the output has the agents' leading shape and a last axis of 2.
"""

import json

import numpy as np

from .safetensors import read_safetensors


def _net_config(meta, path):
    try:
        return json.loads(meta["net_config"])
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path}: no valid `net_config` metadata ({e}); not an acp-gpu checkpoint") from e


def _actor_tensors(path, prefix="actor"):
    tensors, meta = read_safetensors(path)
    cfg = _net_config(meta, path)
    p = prefix + "."
    own = {k[len(p) :]: v for k, v in tensors.items() if k.startswith(p)}
    if not own:
        raise ValueError(f"{path}: no tensor under the prefix `{prefix}`")
    return own, cfg


def _flat_obs(obs, n_uavs):
    """``(s [B,5], u [B,M,5], mu [B,M], e [B,K,4], mp [B,K], lead)`` from either layout."""
    s = np.asarray(obs["self_feat"])
    lead = s.shape[:-1]
    b = int(np.prod(lead))
    s = s.reshape(b, -1)
    u = np.asarray(obs["nbr_feat"]).reshape(b, -1, s.shape[1])
    mu = np.asarray(obs["nbr_mask"]).reshape(b, -1)
    mp = np.asarray(obs["poi_mask"]).reshape(b, -1)
    k = mp.shape[1]
    e = np.asarray(obs["poi_feat"]).reshape(-1, k, 4)
    if b != e.shape[0] * n_uavs:
        raise ValueError(
            f"obs: {b} agents but poi_feat holds {e.shape[0]} envs of {n_uavs} UAVs (docs/MODEL.md)"
        )
    return s, u, mu, np.repeat(e, n_uavs, axis=0), mp, lead


class NumpyActor:
    """The actor of a checkpoint as a NumPy forward (float64), for checking and for
    environments without torch. ``NumpyActor(path)(obs) -> actions``."""

    def __init__(self, path, prefix="actor"):
        t, cfg = _actor_tensors(path, prefix)
        self.cfg = cfg
        self.w = {k: v.astype(np.float64) for k, v in t.items()}

    def _lin(self, name, x):
        return x @ self.w[name + ".weight"].T + self.w[name + ".bias"]

    def _attend(self, q, x, m, typ):
        heads = self.cfg["heads"]
        kk = self._lin(f"enc.{typ}.k", x)  # [B, J, D]
        vv = self._lin(f"enc.{typ}.v", x)
        b, j, d = kk.shape
        dh = d // heads
        qh = q.reshape(b, 1, heads, dh)
        scores = (kk.reshape(b, j, heads, dh) * qh).sum(-1) / np.sqrt(dh)  # [B, J, H]
        valid = (m > 0.5)[:, :, None]
        scores = np.where(valid, scores, -np.inf)
        top = np.max(np.where(valid, scores, -1e300), axis=1, keepdims=True)
        w = np.where(valid, np.exp(scores - top), 0.0)
        den = w.sum(axis=1, keepdims=True)
        a = w / np.where(den > 0, den, 1.0)
        o = (a[..., None] * vv.reshape(b, j, heads, dh)).sum(axis=1).reshape(b, d)
        att = self._lin(f"enc.{typ}.o", o)
        return np.where(valid.any(axis=1), att, 0.0)

    def __call__(self, obs):
        s, u, mu, e, mp, lead = _flat_obs(obs, self.cfg["n_uavs"])
        s, u, mu, e, mp = (np.asarray(x, dtype=np.float64) for x in (s, u, mu, e, mp))
        if self.cfg["arch"] == "transformer":
            q = self._lin("enc.q", s)
            z = np.concatenate(
                [self._lin("enc.self", s), self._attend(q, u, mu, "uav"), self._attend(q, e, mp, "poi")],
                axis=1,
            )
        else:
            x = np.concatenate(
                [s, (u * mu[..., None]).reshape(len(s), -1), (e * mp[..., None]).reshape(len(s), -1)], axis=1
            )
            z = self._lin("enc.fc", x)
        h = np.maximum(self._lin("fc1", np.maximum(z, 0.0)), 0.0)
        return np.tanh(self._lin("fc2", h)).reshape(*lead, 2)


def load_actor(path, prefix="actor"):
    """The actor of an ``acp-gpu`` checkpoint (``best.safetensors``, ``nn dump``'s
    ``model.safetensors``) as a ``torch.nn.Module``: ``module(obs) -> actions`` where ``obs`` is
    a dict of tensors or arrays in either layout; ``module.state_dict()`` has the checkpoint's
    names without the prefix. Needs torch (``pip install ./python[torch]``)."""
    try:
        import torch
    except ImportError as e:
        raise ImportError(
            "load_actor needs torch (pip install torch); NumpyActor(path) is the same forward in NumPy"
        ) from e
    from ._torch_actor import build

    tensors, cfg = _actor_tensors(path, prefix)
    module = build(cfg)
    module.load_state_dict({k: torch.from_numpy(v) for k, v in tensors.items()}, strict=True)
    module.eval()
    return module
