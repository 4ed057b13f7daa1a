"""Unpickling of ``VecEnv`` (docs/PYTHON.md, "Pickling"): ``VecEnv.__reduce__`` names this
function, which rebuilds the env from its config text and replays the actions since its last
reset. A plain Python function, so pickle finds it by module and name."""

from ._native import VecEnv


def rebuild_vecenv(*state):
    return VecEnv._from_state(*state)
