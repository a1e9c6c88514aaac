"""Read a `weights.pt` state_dict into numpy arrays without importing torch (0.9 s, ~250 MB).

`torch.save` writes a zip archive: `<name>/data.pkl` pickles the dict, each tensor as a call of
`torch._utils._rebuild_tensor_v2(storage, offset, size, stride, ...)` whose storage is a
persistent id naming the raw little-endian bytes in `<name>/data/<key>`. The unpickler here
resolves only those names (to plain functions of this module) and builds nothing else than
dicts, tuples, lists, numbers and strings, so a tampered pickle cannot run code; like
`torch.load(weights_only=True)` it refuses what it does not know. Anything outside this narrow
format raises `UnsupportedWeights`, and the caller then asks torch itself (the reference reader).
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_DTYPES = {
    "FloatStorage": np.float32,
    "DoubleStorage": np.float64,
    "HalfStorage": np.float16,
}


class UnsupportedWeights(Exception):
    """The file is not a plain torch state_dict of float tensors as this reader knows it."""


@dataclass(frozen=True)
class _StorageType:
    dtype: type


@dataclass(frozen=True)
class _Storage:
    dtype: type
    key: str
    numel: int


def _ordered_dict(*args: object) -> collections.OrderedDict:
    return collections.OrderedDict(*args)


class _StateDictUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, storages: dict[str, bytes]) -> None:
        super().__init__(io.BytesIO(data))
        self._storages = storages

    def find_class(self, module: str, name: str) -> object:
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return self._rebuild_tensor
        if module == "collections" and name == "OrderedDict":
            return _ordered_dict
        if module == "torch" and name in _DTYPES:
            return _StorageType(_DTYPES[name])
        raise UnsupportedWeights(f"{module}.{name} in the pickle")

    def persistent_load(self, pid: object) -> _Storage:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"):
            raise UnsupportedWeights(f"persistent id {pid!r:.60}")
        _, storage_type, key, _location, numel = pid
        if not isinstance(storage_type, _StorageType) or not isinstance(key, str) or not isinstance(numel, int):
            raise UnsupportedWeights("malformed storage reference")
        return _Storage(storage_type.dtype, key, numel)

    def _rebuild_tensor(self, storage: object, offset: object, size: object, stride: object,
                        *_rest: object) -> np.ndarray:
        if not isinstance(storage, _Storage) or storage.key not in self._storages:
            raise UnsupportedWeights("tensor without its storage")
        if not (isinstance(offset, int) and _ints(size) and _ints(stride) and len(size) == len(stride)):
            raise UnsupportedWeights("malformed tensor")
        flat = np.frombuffer(self._storages[storage.key], dtype=np.dtype(storage.dtype).newbyteorder("<"))
        if len(flat) != storage.numel:
            raise UnsupportedWeights(f"storage {storage.key} holds {len(flat)} values, not {storage.numel}")
        if any(n == 0 for n in size):
            return np.zeros(size, dtype=np.float64)
        last = offset + sum((n - 1) * s for n, s in zip(size, stride, strict=True))
        if offset < 0 or min(stride, default=0) < 0 or last >= len(flat):
            raise UnsupportedWeights("tensor reaches outside its storage")
        view = np.lib.stride_tricks.as_strided(
            flat[offset:], shape=size, strides=[s * flat.itemsize for s in stride], writeable=False
        )
        return np.array(view, dtype=np.float64)


def _ints(seq: object) -> bool:
    return isinstance(seq, tuple) and all(isinstance(n, int) and n >= 0 for n in seq)


def read_state_dict(path: Path) -> dict[str, np.ndarray]:
    """The tensors of a torch state_dict file as float64 arrays, keyed by name.

    Raises OSError when the file cannot be read and UnsupportedWeights for anything else.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            pickles = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
            if len(pickles) != 1:
                raise UnsupportedWeights("not a torch zip archive")
            prefix = pickles[0][: -len("data.pkl")]
            if prefix + "byteorder" in names and archive.read(prefix + "byteorder").strip() != b"little":
                raise UnsupportedWeights("big-endian storages")
            storages = {n[len(prefix) + 5:]: archive.read(n) for n in names if n.startswith(prefix + "data/")}
            state = _StateDictUnpickler(archive.read(pickles[0]), storages).load()
    except (UnsupportedWeights, OSError):
        raise
    except Exception as e:  # a damaged archive or pickle: zipfile and pickle raise many types
        raise UnsupportedWeights(f"{type(e).__name__}: {e}") from None
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, np.ndarray) for k, v in state.items()
    ):
        raise UnsupportedWeights("not a state_dict of tensors")
    return dict(state)
