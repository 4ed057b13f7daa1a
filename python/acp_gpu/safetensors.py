"""A minimal reader of the safetensors files ``acp-gpu`` writes (F32 tensors, string metadata),
so the package needs no ``safetensors`` dependency: 8-byte little-endian header length, a JSON
header ``{name: {dtype, shape, data_offsets}, "__metadata__": {...}}``, then the data."""

import json
import struct

import numpy as np

_DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "I32": np.int32, "U8": np.uint8}


def read_safetensors(path):
    """``(tensors, metadata)``: a dict of NumPy arrays by name and the ``__metadata__`` dict."""
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) < 8:
        raise ValueError(f"{path}: not a safetensors file (shorter than its 8-byte header length)")
    (n,) = struct.unpack("<Q", raw[:8])
    if 8 + n > len(raw):
        raise ValueError(f"{path}: header length {n} runs past the end of the file")
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {}) or {}
    data = memoryview(raw)[8 + n :]
    out = {}
    for name, h in header.items():
        dt = _DTYPES.get(h["dtype"])
        if dt is None:
            raise ValueError(f"{path}: tensor `{name}` has dtype {h['dtype']}, not supported")
        a, b = h["data_offsets"]
        arr = np.frombuffer(data[a:b], dtype=np.dtype(dt).newbyteorder("<"))
        out[name] = arr.reshape(h["shape"]).astype(dt, copy=True)
    return out, meta
