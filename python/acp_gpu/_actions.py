"""The adapters' action checks, with ``VecEnv.step``'s words: an action that is not a real-number
array, has the wrong shape or holds a NaN or an infinity raises ``ValueError`` before anything is
reshaped or stepped. Unlike ``VecEnv.step`` (float32 only, no hidden copy) the adapters take
any integer or float dtype and convert it to float32, as Gymnasium's ``Box`` does."""

import numpy as np


def _value(v):
    """A value as ``VecEnv.step`` (Rust) prints it: ``NaN``, ``inf``, ``-inf``."""
    if np.isnan(v):
        return "NaN"
    return str(float(v)) if np.isfinite(v) else ("inf" if v > 0 else "-inf")


def check_actions(a, shape, name="actions", dims="[num_envs, num_uavs, 2]"):
    """``a`` as a float32 array of ``shape``, or ``ValueError`` naming ``name`` (``actions``, an
    agent's ``actions['uav_0']``) and the expected layout ``dims``."""
    want = list(shape)
    try:
        arr = np.asarray(a)
    except (ValueError, TypeError) as e:  # ragged nested lists
        raise ValueError(
            f"{name}: expected a numpy float32 array of shape {want}, got {type(a).__name__} ({e})"
        ) from None
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: dtype {arr.dtype}, expected float32 (use a.astype(np.float32))")
    if list(arr.shape) != want:
        raise ValueError(f"{name}: shape {list(arr.shape)}, expected {dims} = {want}")
    with np.errstate(over="ignore"):
        out = arr.astype(np.float32, copy=False)
    # After the conversion, so a float64 beyond float32's range (inf in float32) is caught too.
    bad = ~np.isfinite(out)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        at = f"[{', '.join(map(str, idx))}]" if idx else ""
        v = _value(arr[idx]) + (" (inf as float32)" if np.isfinite(arr[idx]) else "")
        raise ValueError(f"{name}{at} = {v}: actions must be finite (values outside [-1, 1] are clamped)")
    return out
