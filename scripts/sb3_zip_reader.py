#!/usr/bin/env python3
"""Reads a Stable-Baselines3 model zip for `protosac import --sb3` (cli/src/cli/import/).

Only reads; every decision (which algorithm, which policy, what maps to what, what is
refused) is the Rust side's. What it needs from Python is what only Python can read:

- `policy.pth` and `pytorch_variables.pth`, written by `torch.save` (SB3's save_util.py,
  `save_to_zip_file`): loaded with `torch.load(weights_only=True)`, so no code in them runs;
- the two spaces, which SB3 stores only as cloudpickle (`data`'s `:serialized:` fields;
  the readable copies are numpy's printed arrays, rounded): unpickled with plain `pickle`,
  which needs gymnasium and numpy only. That runs what the pickle says, as SB3's own
  `load` does: import only zips you trust;
- `train_freq` (a pickled SB3 namedtuple): read where stable_baselines3 is importable, else null.

Usage: sb3_zip_reader.py MODEL.zip TENSORS_OUT.safetensors

On success it writes every tensor to TENSORS_OUT (safetensors, float32; the policy's under
their state_dict names, pytorch_variables' as `pytorch_variables.NAME`) and prints one JSON
object on stdout: `sb3_version`, `files` (the zip's entries), `data` (`data`'s JSON with the
`:serialized:` blobs removed, readable fields kept), `observation_space` / `action_space`
(`{"type", "shape", "dtype", "low", "high"}`, bounds for a Box only, ±inf as ±float32 max
as the Gymnasium bridge writes them), `train_freq` (`{"frequency", "unit"}` or null),
`tensors` (name → shape). A zip it cannot read gives `{"error": KIND, "message": ...}` on
stdout (exit 0): KIND is `not_a_zip`, `missing_entry`, `bad_data` or `bad_tensors`.
"""

import base64
import json
import pickle
import struct
import sys
import zipfile

import numpy as np


class ReadError(Exception):
    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind


# The float32 range: the bridge (inspector-envs/src/bridge/info.rs) writes unbounded Box
# dimensions as ±float32 max, so that checkpoint configs hold finite JSON numbers.
F32_MAX = float(np.finfo(np.float32).max)


def finite_bounds(values):
    a = np.asarray(values, dtype=np.float32).reshape(-1)
    if np.isnan(a).any():
        raise ReadError("bad_data", "a space bound is NaN")
    return [float(v) for v in np.clip(a, -F32_MAX, F32_MAX)]


def space(entry, name):
    """The space's type and, for a Box, its shape and exact float32 bounds."""
    if not isinstance(entry, dict) or ":serialized:" not in entry:
        raise ReadError("bad_data", f"`data` has no serialized `{name}`")
    kind = entry.get(":type:", "")
    try:
        obj = pickle.loads(base64.b64decode(entry[":serialized:"]))
    except Exception as e:  # noqa: BLE001 - any unpickling failure is reported, not raised
        raise ReadError("bad_data", f"cannot unpickle `{name}` ({kind}): {type(e).__name__}: {e}") from e
    out = {"type": type(obj).__name__, "shape": list(getattr(obj, "shape", None) or []),
           "dtype": str(getattr(obj, "dtype", ""))}
    if type(obj).__name__ == "Box":
        out["low"], out["high"] = finite_bounds(obj.low), finite_bounds(obj.high)
    return out


def train_freq(entry):
    """SB3's TrainFreq(frequency, unit), where stable_baselines3 is importable to unpickle it."""
    if not isinstance(entry, dict) or ":serialized:" not in entry:
        return None
    try:
        tf = pickle.loads(base64.b64decode(entry[":serialized:"]))
        return {"frequency": int(tf.frequency), "unit": str(tf.unit.value)}
    except Exception:  # noqa: BLE001 - without SB3 the value stays unknown (null)
        return None


def readable(data):
    """`data` without the base64 pickles: what SB3 writes for humans and other languages."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict) and ":serialized:" in value:
            value = {k: v for k, v in value.items() if k != ":serialized:"}
        out[key] = value
    return out


def load_tensors(archive, entry):
    import io

    import torch

    try:
        with archive.open(entry) as f:
            obj = torch.load(io.BytesIO(f.read()), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise ReadError("bad_tensors", f"`{entry}` is not a torch state dict: {type(e).__name__}: {e}") from e
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ReadError("bad_tensors", f"`{entry}` does not hold a dict of tensors")
    return {k: v.detach().to(torch.float32).contiguous().numpy() for k, v in obj.items()}


def write_safetensors(path, tensors):
    """A plain safetensors file (docs/checkpoint-format.md's layout), float32 little endian."""
    header, blobs, offset = {}, [], 0
    for name, array in tensors.items():
        raw = np.ascontiguousarray(array, dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(array.shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    encoded = json.dumps(header).encode()
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(encoded)))
        f.write(encoded)
        for raw in blobs:
            f.write(raw)


def read(zip_path, tensors_out):
    try:
        archive = zipfile.ZipFile(zip_path)
        names = archive.namelist()
        bad_member = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ReadError("not_a_zip", f"not a readable zip file: {e}") from e
    if bad_member is not None:
        raise ReadError("not_a_zip", f"zip entry `{bad_member}` is corrupt (CRC mismatch)")
    for needed in ("data", "policy.pth"):
        if needed not in names:
            raise ReadError("missing_entry", f"no `{needed}` in the zip (entries: {', '.join(names)}): not an SB3 model zip")
    try:
        data = json.loads(archive.read("data"))
    except (ValueError, UnicodeDecodeError) as e:
        raise ReadError("bad_data", f"`data` is not JSON: {e}") from e
    if not isinstance(data, dict):
        raise ReadError("bad_data", "`data` is not a JSON object")
    tensors = load_tensors(archive, "policy.pth")
    if "pytorch_variables.pth" in names:
        for k, v in load_tensors(archive, "pytorch_variables.pth").items():
            tensors[f"pytorch_variables.{k}"] = v
    version = archive.read("_stable_baselines3_version").decode().strip() if "_stable_baselines3_version" in names else None
    result = {
        "sb3_version": version,
        "files": names,
        "data": readable(data),
        "observation_space": space(data.get("observation_space"), "observation_space"),
        "action_space": space(data.get("action_space"), "action_space"),
        "train_freq": train_freq(data.get("train_freq")),
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
    }
    write_safetensors(tensors_out, tensors)
    return result


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    try:
        result = read(sys.argv[1], sys.argv[2])
    except ReadError as e:
        result = {"error": e.kind, "message": str(e)}
    # allow_nan=False: a NaN that slipped through fails here rather than as invalid JSON in Rust.
    print(json.dumps(result, allow_nan=False))


if __name__ == "__main__":
    main()
