"""A minimal reader of the safetensors files ``acp-gpu`` writes (F32 tensors, string metadata),
so the package needs no ``safetensors`` dependency: 8-byte little-endian header length, a JSON
header ``{name: {dtype, shape, data_offsets}, "__metadata__": {...}}``, then the data.

Every file ``acp-gpu`` writes carries the SHA-256 of its data section (the bytes after the
header) in the metadata key ``data_sha256``; the reader checks it, as the Rust readers do
(docs/RELIABILITY.md), and refuses a file without it. ``add_checksum`` adds it to a file one
trusts (written by an older ``acp-gpu``)."""

import hashlib
import json
import struct

import numpy as np

_DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "I32": np.int32, "U8": np.uint8}


DATA_SHA256_KEY = "data_sha256"

# The largest file read (as the Rust readers' bound, acp_gpu::bounded::TENSOR_FILE_BYTES).
_MAX_BYTES = 4 << 30


def _split(path, raw):
    if len(raw) < 8:
        raise ValueError(f"{path}: not a safetensors file (shorter than its 8-byte header length)")
    (n,) = struct.unpack("<Q", raw[:8])
    if 8 + n > len(raw):
        raise ValueError(f"{path}: header length {n} runs past the end of the file")
    header = json.loads(raw[8 : 8 + n])
    if not isinstance(header, dict):
        raise ValueError(f"{path}: the header is not a JSON object")
    return header, raw[8 + n :]


def _read(path):
    with open(path, "rb") as f:
        raw = f.read(_MAX_BYTES + 1)
    if len(raw) > _MAX_BYTES:
        raise ValueError(f"{path}: larger than {_MAX_BYTES} bytes")
    return raw


def add_checksum(path, out=None):
    """Writes ``path`` (or ``out``) with the ``data_sha256`` of its data in its metadata: for a
    file written by an ``acp-gpu`` older than the check, which its readers now refuse. The data
    bytes are unchanged; only vouch for a file you trust."""
    header, data = _split(path, _read(path))
    meta = header.get("__metadata__") or {}
    meta[DATA_SHA256_KEY] = hashlib.sha256(data).hexdigest()
    header["__metadata__"] = meta
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)
    with open(out or path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + data)


def read_safetensors(path):
    """``(tensors, metadata)``: a dict of NumPy arrays by name and the ``__metadata__`` dict."""
    raw = _read(path)
    header, section = _split(path, raw)
    meta = header.pop("__metadata__", {}) or {}
    want = meta.get(DATA_SHA256_KEY)
    if want is None:
        raise ValueError(
            f"{path}: no `{DATA_SHA256_KEY}` in its metadata: written by an older acp-gpu, or its "
            "header is damaged (acp_gpu.safetensors.add_checksum adds it to a file you trust)"
        )
    if hashlib.sha256(section).hexdigest() != want:
        raise ValueError(
            f"{path}: the tensor data do not match their checksum (`{DATA_SHA256_KEY}`): "
            "the file is corrupt or was edited"
        )
    data = memoryview(section)
    out = {}
    for name, h in header.items():
        dt = _DTYPES.get(h["dtype"])
        if dt is None:
            raise ValueError(f"{path}: tensor `{name}` has dtype {h['dtype']}, not supported")
        a, b = h["data_offsets"]
        arr = np.frombuffer(data[a:b], dtype=np.dtype(dt).newbyteorder("<"))
        out[name] = arr.reshape(h["shape"]).astype(dt, copy=True)
    return out, meta
