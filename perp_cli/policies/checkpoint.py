"""Resume checkpoint files (design §8.3): data only, never a pickle.

A checkpoint lives in the store's ``.resume/<id>/``, and ids can be computed in advance by
anyone who can write there; so reading one must run nothing it holds. A file is ``MAGIC``,
the sha256 of the rest, then an uncompressed zip of three members:

- ``state.json``: everything that is not an array, as JSON; arrays, numpy scalars, bytes and
  tuples stand in it as one-key objects (``{"$array": "a0"}``, ``_encode``);
- ``arrays.npz``: those arrays, read back with ``allow_pickle=False``;
- ``parameters.pth``: the model's state_dicts (policy and optimizer), read back with
  ``torch.load(weights_only=True)``, which restores tensors and plain containers only.

A file that is not one, was cut short or does not parse is ``Unusable``, with the reason in
a few words: the training then starts from scratch and says so. The first format
(``PERPCKP1``) was a pickle: it is recognised and never opened.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

MAGIC = b"PERPCKP2"
#: The first format's magic: its payload was a pickle, which perp no longer reads.
_PICKLED = b"PERPCKP1"
_STATE, _ARRAYS, _PARAMETERS = "state.json", "arrays.npz", "parameters.pth"
#: The one-key objects that stand for what JSON cannot hold.
_TAGS = ("$array", "$scalar", "$bytes", "$tuple")


class Unusable(Exception):
    """A checkpoint that cannot be resumed from; the message says why."""


# --------------------------------------------------------------------------- encoding


def _encode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    """``value`` as JSON data, its arrays moved into ``arrays``; exact for every float (JSON
    writes ``repr``), and numpy scalars keep their dtype (a float32 reward stays one)."""
    if isinstance(value, np.ndarray | np.generic | bytes):
        key = f"a{len(arrays)}"
        if isinstance(value, bytes):
            arrays[key] = np.frombuffer(value, dtype=np.uint8)
            return {"$bytes": key}
        arrays[key] = np.asarray(value)
        return {"$scalar" if isinstance(value, np.generic) else "$array": key}
    if isinstance(value, tuple):
        return {"$tuple": [_encode(item, arrays) for item in value]}
    if isinstance(value, list):
        return [_encode(item, arrays) for item in value]
    if isinstance(value, dict):
        if not all(isinstance(key, str) and not key.startswith("$") for key in value):
            raise TypeError(f"a checkpoint's dict keys are plain strings, not {list(value)[:3]}")
        return {key: _encode(item, arrays) for key, item in value.items()}
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"a checkpoint holds no {type(value).__name__}")


def _decode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, list):
        return [_decode(item, arrays) for item in value]
    if not isinstance(value, dict):
        return value
    if len(value) == 1 and next(iter(value)) in _TAGS:
        ((tag, ref),) = value.items()
        if tag == "$tuple":
            if not isinstance(ref, list):
                raise Unusable("corrupted (a tuple that is not a list)")
            return tuple(_decode(item, arrays) for item in ref)
        if not isinstance(ref, str) or ref not in arrays:
            raise Unusable("corrupted (an array it does not hold)")
        array = arrays[ref]
        if tag == "$bytes":
            return array.astype(np.uint8, copy=False).tobytes()
        return array[()] if tag == "$scalar" else array
    return {key: _decode(item, arrays) for key, item in value.items()}


# --------------------------------------------------------------------------- files


def write(path: Path, payload: dict[str, Any], parameters: dict[str, Any]) -> None:
    """Write atomically (a ``.partial`` file renamed over ``path``, both fsynced)."""
    import torch

    arrays: dict[str, np.ndarray] = {}
    # Keys in their order: a curve row's order is its Parquet file's column order.
    state = json.dumps(_encode(payload, arrays)).encode()
    packed_arrays, packed_parameters = io.BytesIO(), io.BytesIO()
    np.savez(packed_arrays, allow_pickle=False, **arrays)
    torch.save(parameters, packed_parameters)
    body = io.BytesIO()
    with zipfile.ZipFile(body, "w", compression=zipfile.ZIP_STORED) as archive:
        archive.writestr(_STATE, state)
        archive.writestr(_ARRAYS, packed_arrays.getvalue())
        archive.writestr(_PARAMETERS, packed_parameters.getvalue())
    data = body.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with partial.open("wb") as handle:
        handle.write(MAGIC + hashlib.sha256(data).digest() + data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(payload, parameters)`` of a checkpoint file; ``Unusable`` if it is not one, is not
    intact or does not parse. Nothing in it is executed, whatever it holds."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise Unusable(f"unreadable ({exc.strerror or exc})") from None
    head = len(MAGIC)
    if raw[:head] == _PICKLED:
        raise Unusable("of an older format, a pickle, which perp no longer opens")
    if raw[:head] != MAGIC or len(raw) < head + 32:
        raise Unusable("not a perp checkpoint")
    digest, data = raw[head : head + 32], raw[head + 32 :]
    if hashlib.sha256(data).digest() != digest:
        raise Unusable("corrupted: its sha256 does not match")
    try:
        payload, parameters = _parse(data)
    except Unusable:
        raise
    except Exception as exc:  # zipfile, json, numpy's or torch's refusal, a wrong shape
        raise Unusable(f"corrupted ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or not isinstance(parameters, dict):
        raise Unusable("corrupted (not a checkpoint's contents)")
    return payload, parameters


def _parse(data: bytes) -> tuple[Any, Any]:
    import torch

    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        if sorted(archive.namelist()) != sorted((_STATE, _ARRAYS, _PARAMETERS)):
            raise Unusable("corrupted (other members than a checkpoint's)")
        state = json.loads(archive.read(_STATE))
        with np.load(io.BytesIO(archive.read(_ARRAYS)), allow_pickle=False) as packed:
            arrays = {name: packed[name] for name in packed.files}
        parameters = torch.load(
            io.BytesIO(archive.read(_PARAMETERS)), map_location="cpu", weights_only=True
        )
    return _decode(state, arrays), parameters
