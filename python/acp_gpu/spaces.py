"""Gymnasium spaces of the observation layout (docs/MODEL.md): every feature and mask is in
``[0, 1]`` (normalised energy and position, border flag, slot fraction, coverage share, link
share)."""

import numpy as np
from gymnasium import spaces


def box(shape, low=0.0, high=1.0):
    return spaces.Box(low=low, high=high, shape=tuple(shape), dtype=np.float32)


def agent_obs_space(n, m, k):
    """One UAV's observation (``poi_feat`` is its env's)."""
    return spaces.Dict(
        {
            "self_feat": box((5,)),
            "nbr_feat": box((m, 5)),
            "nbr_mask": box((m,)),
            "poi_feat": box((k, 4)),
            "poi_mask": box((k,)),
        }
    )


def env_obs_space(n, m, k):
    """One env's observation: the agents' rows stacked (``[N, ...]``), ``poi_feat [K, 4]``."""
    return spaces.Dict(
        {
            "self_feat": box((n, 5)),
            "nbr_feat": box((n, m, 5)),
            "nbr_mask": box((n, m)),
            "poi_feat": box((k, 4)),
            "poi_mask": box((n, k)),
        }
    )


# The order in which ``flat_obs=True`` concatenates the arrays (each flattened C-order): the
# ``Dict`` spaces' own key order, so the vector is ``gymnasium.spaces.flatten(dict_space, obs)``.
FLAT_KEYS = ("nbr_feat", "nbr_mask", "poi_feat", "poi_mask", "self_feat")


def flat_box(dict_space):
    """The ``Box`` of ``dict_space``'s arrays concatenated in ``FLAT_KEYS`` order."""
    assert tuple(dict_space.keys()) == FLAT_KEYS, tuple(dict_space.keys())
    size = sum(int(np.prod(dict_space[k].shape)) for k in FLAT_KEYS)
    return box((size,))
