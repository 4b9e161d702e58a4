"""Reads a protosac training recording back with each format's own reader; prints one JSON
document on stdout (cli/tests/integration/recordings.rs checks it against what the trainer reported).

    python read_recording.py mcap run.mcap   # Python `mcap` (pip mcap==1.6.0)
    python read_recording.py rrd run.rrd     # rerun-sdk==0.36.3: rerun.experimental.RrdReader
    python read_recording.py blueprint run.rrd   # the viewer layouts (blueprints) in the file

A file cut short by a killed run is read up to where its reader stops: `complete` is false
and `error` says why it stopped.

mcap: {"complete", "summary_message_count", "chunk_count", "metadata", "error",
       "topics": {topic: {"schema", "schema_encoding", "message_encoding", "messages": [...]}}}
  JSON messages are decoded; a foxglove.CompressedImage's base64 `data` is replaced by
  {"png": bool, "bytes", "width", "height"}.
rrd:  {"recordings": [application ids], "error", "entities": {path: [row, ...]}}
  a row holds "step" (None for static rows) and each component's value: Scalars and BarChart
  values as lists of numbers, texts as strings, image blobs as {"png", "bytes", ...}.
blueprint: {"blueprints": {recording id: layout}, "activations": [{"blueprint", "make_active",
       "make_default"}] in file order (`rerun rrd print`: the viewer opens the last one made
       active), "error"}
  layout: {"application_id", "auto_layout", "auto_views", "timeline", "root": node}; a node is
  {"container": "Tabs"|"Horizontal"|"Vertical"|"Grid", "name", "grid_columns", "contents": [node]}
  or {"view": class ("TimeSeries", "BarChart", "2D", "TextLog", ...), "name", "origin",
  "contents": [query, ...], "time_range": a time series' x range, {"start", "end"} (None:
  unbounded), or None when the view has none}.
"""

import base64
import json
import os
import re
import struct
import subprocess
import sys
import uuid

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_info(data):
    data = bytes(data)
    ok = data[:8] == PNG_MAGIC and len(data) >= 24
    width, height = struct.unpack(">II", data[16:24]) if ok else (0, 0)
    return {"png": ok, "bytes": len(data), "width": width, "height": height}


def read_mcap(path):
    from mcap.reader import NonSeekingReader, make_reader

    out = {"complete": False, "summary_message_count": None, "chunk_count": None, "metadata": {},
           "error": None, "topics": {}}
    # A finished file has a summary section and footer; the seeking reader finds them.
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None:
                out["complete"] = True
                if summary.statistics is not None:
                    out["summary_message_count"] = summary.statistics.message_count
                out["chunk_count"] = len(summary.chunk_indexes)
                out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception as e:  # noqa: BLE001 - a truncated file has no footer
            out["summary_error"] = f"{type(e).__name__}: {e}"
    # Every message in file order: the non-seeking reader needs no summary, so it also reads
    # the complete chunks of a file whose writer was killed.
    with open(path, "rb") as f:
        try:
            # File order: log_time_order=True would sort the whole file first, and a cut-off
            # file would then yield nothing.
            for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                topic = out["topics"].setdefault(channel.topic, {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "messages": [],
                })
                msg = json.loads(message.data) if channel.message_encoding == "json" else None
                if schema is not None and schema.name == "foxglove.CompressedImage":
                    msg["data"] = png_info(base64.b64decode(msg["data"]))
                topic["messages"].append(msg)
        except Exception as e:  # noqa: BLE001
            out["error"] = f"{type(e).__name__}: {e}"
    return out


def simplify(component, value):
    """One row's value of one component, in plain JSON."""
    if value is None:
        return None
    if component.endswith(":blob"):
        return [png_info(v) for v in value]
    if component == "BarChart:values":
        return [v["buffer"] for v in value]
    if len(value) == 1 and isinstance(value[0], str):
        return value[0]
    return value


def read_rrd(path):
    import rerun.experimental as rrx

    out = {"recordings": [], "error": None, "entities": {}}
    try:
        reader = rrx.RrdReader(path)
        out["recordings"] = [r.application_id for r in reader.recordings()]
        for chunk in reader.stream():
            batch = chunk.to_record_batch()
            names = batch.schema.names
            steps = batch.column("step").to_pylist() if "step" in names else [None] * batch.num_rows
            rows = [{"step": s} for s in steps]
            for name in names:
                if name in ("rerun.controls.RowId", "log_time", "log_tick", "step"):
                    continue
                for row, value in zip(rows, batch.column(name).to_pylist()):
                    row[name] = simplify(name, value)
            out["entities"].setdefault(chunk.entity_path, []).extend(rows)
    except Exception as e:  # noqa: BLE001 - a killed run's file ends mid-way
        out["error"] = f"{type(e).__name__}: {e}"
    for rows in out["entities"].values():
        rows.sort(key=lambda r: -1 if r["step"] is None else r["step"])
    return out


CONTAINER_KINDS = {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}
ACTIVATION = re.compile(r'BlueprintActivationCommand\(StoreId\(Blueprint, "[^"]*", "([^"]+)"\), '
                        r'make_active: (true|false), make_default: (true|false)\)')


def blueprint_entities(reader, store):
    """{entity path: {component: value}} of one blueprint store, the last row winning."""
    entities = {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        fields = entities.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if ":" not in name:
                continue
            for value in batch.column(name).to_pylist():
                if value is not None:
                    fields[name] = value
    return entities


def one(fields, component):
    value = fields.get(component)
    return value[0] if value else None


def blueprint_node(entities, path):
    """The container or view at `path` (`container/ID` or `view/ID`), children resolved."""
    fields = entities.get("/" + path.lstrip("/"), {})
    if path.lstrip("/").startswith("container/"):
        kind = one(fields, "ContainerBlueprint:container_kind")
        return {"container": CONTAINER_KINDS.get(kind, kind),
                "name": one(fields, "ContainerBlueprint:display_name"),
                "grid_columns": one(fields, "ContainerBlueprint:grid_columns"),
                "contents": [blueprint_node(entities, c)
                             for c in fields.get("ContainerBlueprint:contents") or []]}
    contents = entities.get("/" + path.lstrip("/") + "/ViewContents", {})
    time_axis = entities.get("/" + path.lstrip("/") + "/TimeAxis", {})
    return {"view": one(fields, "ViewBlueprint:class_identifier"),
            "name": one(fields, "ViewBlueprint:display_name"),
            "origin": one(fields, "ViewBlueprint:space_origin"),
            "contents": contents.get("ViewContents:query") or [],
            "time_range": one(time_axis, "TimeAxis:view_range")}


def read_blueprint(path):
    import rerun.experimental as rrx

    out = {"blueprints": {}, "activations": [], "error": None}
    try:
        reader = rrx.RrdReader(path)
        for store in reader.blueprints():
            entities = blueprint_entities(reader, store)
            viewport = entities.get("/viewport", {})
            root = one(viewport, "ViewportBlueprint:root_container")
            out["blueprints"][store.recording_id] = {
                "application_id": store.application_id,
                "auto_layout": one(viewport, "ViewportBlueprint:auto_layout"),
                "auto_views": one(viewport, "ViewportBlueprint:auto_views"),
                "timeline": one(entities.get("/time_panel", {}), "TimePanelBlueprint:timeline"),
                "root": None if root is None else blueprint_node(
                    entities, f"container/{uuid.UUID(bytes=bytes(root))}"),
            }
        # The activation commands are not chunks: the CLI's printer shows them in file order
        # (`--entity /viewport` keeps the rest of the output short).
        rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
        printed = subprocess.run([rerun, "rrd", "print", "--entity", "/viewport", path],
                                 capture_output=True, text=True, check=True).stdout
        out["activations"] = [{"blueprint": m[1], "make_active": m[2] == "true", "make_default": m[3] == "true"}
                              for m in ACTIVATION.finditer(printed)]
    except Exception as e:  # noqa: BLE001
        out["error"] = f"{type(e).__name__}: {e}"
    return out


def main():
    readers = {"mcap": read_mcap, "rrd": read_rrd, "blueprint": read_blueprint}
    if len(sys.argv) != 3 or sys.argv[1] not in readers:
        sys.exit(__doc__)
    kind, path = sys.argv[1], sys.argv[2]
    result = readers[kind](path)
    json.dump(result, sys.stdout)


if __name__ == "__main__":
    main()
