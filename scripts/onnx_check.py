"""Runs an exported policy (`protosac export --onnx`) under onnxruntime against expected outputs.

Usage: onnx_check.py MODEL.onnx CASES.json

CASES.json: {"states": [[...], ...], "expected": {output name: one row (or value) per state}}
(the export test writes it from the torch-free forward and breakdown). Prints one JSON object:
the graph's inputs and outputs with their shapes, whether `onnx.checker.check_model` (full
check, with shape inference) passed, the largest absolute difference per output over all
states run as one batch, how many `most_active` indices differ, and how far a batch of one
state is from its row of the big batch (the batch dimension is dynamic).
"""

import json
import sys

import numpy as np
import onnx
import onnxruntime as ort


def shape(value_info):
    dims = value_info.type.tensor_type.shape.dim
    return [d.dim_param if d.dim_param else d.dim_value for d in dims]


def main():
    model_path, cases_path = sys.argv[1], sys.argv[2]
    with open(cases_path) as f:
        cases = json.load(f)
    model = onnx.load(model_path)
    onnx.checker.check_model(model, full_check=True)
    session = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    input_name = session.get_inputs()[0].name
    states = np.asarray(cases["states"], dtype=np.float32)
    got = dict(zip(names, session.run(None, {input_name: states})))
    report = {
        "checker": "ok",
        "opset": [{"domain": o.domain, "version": o.version} for o in model.opset_import],
        "ir_version": model.ir_version,
        "inputs": {i.name: shape(i) for i in model.graph.input},
        "outputs": {o.name: shape(o) for o in model.graph.output},
        "dtypes": {name: str(value.dtype) for name, value in got.items()},
        "n_states": int(states.shape[0]),
        "max_abs_diff": {},
        "max_rel_diff": {},
    }
    for name, expected in cases["expected"].items():
        exp = np.asarray(expected, dtype=np.float64)
        diff = np.abs(got[name].astype(np.float64) - exp)
        report["max_abs_diff"][name] = float(diff.max())
        report["max_rel_diff"][name] = float((diff / np.maximum(np.abs(exp), 1.0)).max())
        if name == "most_active":
            report["most_active_mismatch"] = int((diff != 0).sum())
    one = dict(zip(names, session.run(None, {input_name: states[:1]})))
    # Not bit-equal: onnxruntime's matrix products block differently by batch size.
    report["batch_one_max_abs_diff"] = max(
        float(np.abs(one[n].astype(np.float64) - got[n][:1].astype(np.float64)).max()) for n in names
    )
    print(json.dumps(report))


if __name__ == "__main__":
    main()
