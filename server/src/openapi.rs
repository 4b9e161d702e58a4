//! The OpenAPI 3.1 description of every route (`GET /openapi.json`). A test checks that it
//! lists exactly the router's routes, and schemathesis fuzzes the server against it.

use serde_json::{json, Value};
use std::sync::OnceLock;

fn error_response(description: &str) -> Value {
    json!({ "description": description, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } })
}

fn json_ok(description: &str, schema: Value) -> Value {
    json!({ "description": description, "content": { "application/json": { "schema": schema } } })
}

fn id_param() -> Value {
    json!({ "name": "id", "in": "path", "required": true, "description": "Model id: the checkpoint path under the models directory without `.safetensors`, components joined by `:`", "schema": { "type": "string", "maxLength": 256, "pattern": "^[A-Za-z0-9:_.@+-]+$" } })
}

fn index_param() -> Value {
    json!({ "name": "i", "in": "path", "required": true, "description": "Prototype index", "schema": { "type": "integer", "minimum": 0 } })
}

fn errors() -> Value {
    json!({
        "400": error_response("Bad input: the message says which parameter and why"),
        "401": error_response("Missing or wrong bearer token (when the server has one)"),
        "404": error_response("Unknown model, prototype or job"),
    })
}

/// 429 of the heavy pool or the pruning queue (with `Retry-After`).
fn busy() -> Value {
    json!({ "description": "Busy: the heavy pool and its queue (or the pruning queue) are full; retry after Retry-After seconds",
        "headers": { "Retry-After": { "schema": { "type": "integer" } } },
        "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } })
}

fn merge(mut a: Value, b: Value) -> Value {
    if let (Some(a), Value::Object(b)) = (a.as_object_mut(), b) {
        a.extend(b);
    }
    a
}

/// `operation` with the heavy pool's 429 among its answers.
fn with_busy(mut operation: Value) -> Value {
    operation["responses"]["429"] = busy();
    operation
}

fn op(summary: &str, params: Vec<Value>, ok: Value) -> Value {
    json!({ "summary": summary, "parameters": params, "responses": merge(json!({ "200": ok }), errors()) })
}

fn build() -> Value {
    let svg = json!({ "description": "SVG image", "content": { "image/svg+xml": { "schema": { "type": "string" } } } });
    let number_list = json!({ "type": "array", "items": { "type": "number" } });
    let nullable_list = json!({ "type": ["array", "null"], "items": { "type": "number" } });
    let dim_schema = json!({ "type": "object", "required": ["name", "unit"], "properties": { "name": {"type": "string"}, "unit": {"type": "string", "description": "empty where the value has no unit"} } });
    let env_metadata_schema = json!({ "type": "object", "required": ["observation", "action", "presets", "default_observation", "angle", "documented"],
                    "description": "What the env's dimensions are called (inspector-envs' metadata table; generic s[i] / a[i] for envs it does not know)",
                    "properties": { "observation": { "type": "array", "items": { "$ref": "#/components/schemas/Dim" }, "description": "One per observation value; empty for image observations" },
                        "action": { "type": "array", "items": { "$ref": "#/components/schemas/Dim" } },
                        "presets": { "type": "array", "items": { "type": "object", "required": ["name", "observation"], "properties": { "name": {"type": "string"}, "observation": number_list } } },
                        "default_observation": { "type": ["array", "null"], "items": {"type": "number"}, "description": "Where an explorer starts (null: the middle of the bounds)" },
                        "angle": { "type": ["object", "null"], "description": "An angle held as cos/sin at these observation indices",
                            "properties": { "name": {"type": "string"}, "cos": {"type": "integer"}, "sin": {"type": "integer"}, "rate": {"type": ["integer", "null"]}, "convention": {"type": "string"} } },
                        "documented": { "type": "boolean", "description": "false: generic names" } } });
    let episodes_param = json!({ "name": "episodes", "in": "query", "required": false, "schema": { "type": "integer", "minimum": 1, "maximum": 200, "default": 30 } });
    let seed_param = json!({ "name": "seed", "in": "query", "required": false, "schema": { "type": "integer", "minimum": 0, "maximum": 4294967295u64, "default": 0 } });
    let fidelity_svg_path = json!({ "get": with_busy(op("The deletion and insertion curves of the fidelity report for these episodes and seed (computed or cached as for /fidelity), drawn as in the reports", vec![id_param(),
                episodes_param.clone(),
                seed_param.clone()],
                svg.clone())) });
    let assets_path = json!({ "get": { "summary": "The dashboard's stylesheet and ES modules (compiled into the binary; open like /)",
                "parameters": [ { "name": "file", "in": "path", "required": true, "schema": { "type": "string", "enum": crate::routes::assets::names() } },
                    { "name": "If-None-Match", "in": "header", "required": false, "schema": { "type": "string" } } ],
                "responses": { "200": { "description": "The file, with an ETag", "content": { "text/css": { "schema": { "type": "string" } }, "text/javascript": { "schema": { "type": "string" } } } },
                    "304": { "description": "Not modified (If-None-Match holds its ETag)" }, "404": error_response("No such asset") } } });
    let mut doc = json!({
        "openapi": "3.1.0",
        "info": {
            "title": "ProtoSAC Inspector explanation server",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Explanations of ProtoSAC (prototype-based SAC) and SAC checkpoints: per-state breakdowns, prototype gallery, fidelity and pruning. Errors are {\"error\": \"...\"} with a 4xx status. With --token (always on a non-loopback address) /api and /explain need `Authorization: Bearer <token>`. Limits: URI 8 KiB, body 1 MiB, 1024 states per batch (--max-batch-states) and 8 MiB per batch answer, fidelity ≤ 200 episodes, pruning ≤ 100 episodes per k. Heavy work (fidelity, batch explain, state.png, pruning) runs on a bounded pool: beyond its workers and queue, 429 with Retry-After."
        },
        "components": {
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer" } },
            "schemas": {
                "Error": { "type": "object", "required": ["error"], "properties": { "error": { "type": "string" } } },
                "ModelSummary": { "type": "object", "required": ["id", "env", "algo", "step", "n_prototypes", "head", "distribution", "obs_dim", "act_dim", "version", "env_metadata"],
                    "properties": { "id": {"type": "string"}, "file": {"type": "string"}, "env": {"type": "string"}, "algo": {"type": "string", "enum": ["sac", "protosac", "shared_pw_net", "mixture_imitation"]},
                        "head": {"type": ["string", "null"], "enum": ["mixture", "linear", null]}, "distribution": {"type": "string", "enum": ["gaussian", "gsde", "deterministic"]},
                        "step": {"type": "integer"}, "seed": {"type": "integer"}, "n_prototypes": {"type": "integer"}, "obs_dim": {"type": "integer"}, "act_dim": {"type": "integer"}, "version": {"type": "integer"},
                        "evaluation": { "type": ["object", "null"], "description": "best.safetensors: the evaluation that made it its run's best model",
                            "properties": { "step": {"type": "integer"}, "mean": {"type": "number"}, "std": {"type": "number"}, "episodes": {"type": "integer"} } },
                        "env_metadata": { "$ref": "#/components/schemas/EnvMetadata" } } },
                "PrototypeTerm": { "type": "object", "required": ["index", "distance", "similarity", "weight", "contribution", "tau", "mu", "sigma", "action_mode", "prediction_weight"],
                    "description": "Mixture head (ProtoSAC, eq. 10-11): weight P_i, contribution P_i mu_i, tau/mu/action_mode set, sigma null under gSDE. Linear head (Shared-PW-Net, eq. 9): weight sim_i / sum sim, contribution W_i sim_i, prediction_weight W's column, tau/mu/sigma/action_mode null.",
                    "properties": { "index": {"type": "integer"}, "distance": {"type": "number"}, "similarity": {"type": "number"}, "tau": {"type": ["number", "null"]}, "weight": {"type": "number"},
                        "mu": nullable_list, "sigma": nullable_list, "action_mode": nullable_list, "prediction_weight": nullable_list, "contribution": number_list } },
                "Explanation": { "type": "object", "required": ["model", "state", "latent", "action", "mean", "distribution", "head", "most_active", "deviation", "prototypes"],
                    "properties": { "model": {"type": "string"}, "state": number_list, "latent": number_list, "action": number_list, "mean": number_list,
                        "distribution": {"type": "string", "enum": ["gaussian", "gsde", "deterministic"]}, "head": {"type": ["string", "null"], "enum": ["mixture", "linear", null]},
                        "std": {"type": ["array", "null"], "items": {"type": "number"}}, "most_active": {"type": ["integer", "null"]},
                        "action_without_most_active": {"type": ["array", "null"], "items": {"type": "number"}}, "deviation": {"type": ["number", "null"]},
                        "n_prototypes": {"type": "integer"}, "prototypes": { "type": "array", "items": { "$ref": "#/components/schemas/PrototypeTerm" } } } },
                "Job": { "type": "object", "required": ["id", "status", "progress"], "properties": { "id": {"type": "integer"}, "kind": {"type": "string"}, "model": {"type": "string"},
                    "status": {"type": "string", "enum": ["queued", "running", "done", "failed", "cancelled"]}, "progress": {"type": "object", "properties": {"done": {"type": "integer"}, "total": {"type": "integer"}}},
                    "result": {"type": "object", "description": "The sweep: points [{removed, kept, mean, std}], removal_order, smallest_kept_95"}, "error": {"type": "string"} } }
            }
        },
        "paths": {
            "/": { "get": { "summary": "The dashboard", "responses": { "200": { "description": "HTML page", "content": { "text/html": { "schema": { "type": "string" } } } } } } },
            "/healthz": { "get": { "summary": "Liveness", "responses": { "200": json_ok("Alive", json!({"type": "object"})) } } },
            "/readyz": { "get": { "summary": "Readiness: the models directory has been scanned", "responses": { "200": json_ok("Ready", json!({"type": "object"})), "503": json_ok("Still loading", json!({"type": "object"})) } } },
            "/metrics": { "get": { "summary": "Prometheus metrics: request counts and latency histograms per route", "responses": { "200": { "description": "Prometheus text format", "content": { "text/plain": { "schema": { "type": "string" } } } } } } },
            "/openapi.json": { "get": { "summary": "This document", "responses": { "200": json_ok("OpenAPI document", json!({"type": "object"})) } } },
            "/explain": { "get": op("Explain one state: prototype weights, Gaussians, action and the action without the most active prototype", vec![
                json!({ "name": "state", "in": "query", "required": true, "description": "Comma-separated observation, e.g. 1,0,0.5 (finite numbers, obs_dim of them)", "schema": { "type": "string" } }),
                json!({ "name": "model", "in": "query", "required": false, "description": "Model id; may be omitted when one model is loaded", "schema": { "type": "string" } }),
                json!({ "name": "top", "in": "query", "required": false, "description": "List only the K heaviest prototypes (more than N: all)", "schema": { "type": "integer", "minimum": 1, "maximum": 1048576 } }),
            ], json_ok("The breakdown", json!({ "$ref": "#/components/schemas/Explanation" }))) },
            "/api/models": { "get": op("List the loaded models", vec![], json_ok("Models", json!({ "type": "array", "items": { "$ref": "#/components/schemas/ModelSummary" } }))) },
            "/api/models/{id}": { "get": op("A model's summary and its whole checkpoint config", vec![id_param()], json_ok("Model", json!({"type": "object"}))) },
            "/api/models/{id}/prototypes": { "get": op("Prototypes by importance descending (τ, or ‖W·i‖₂ for a linear head): importance, tau, mu, sigma, action mode or prediction_weight, source state and step, drift, image URL, gaussian URL (null without sampled per-prototype Gaussians)", vec![id_param(),
                json!({ "name": "top", "in": "query", "required": false, "description": "At most K prototypes (more than N: all)", "schema": { "type": "integer", "minimum": 1, "maximum": 1048576 } })], json_ok("Prototypes", json!({"type": "array", "items": {"type": "object"}}))) },
            "/api/models/{id}/prototypes/{i}/state.png": { "get": with_busy(op("The prototype's source state, rendered", vec![id_param(), index_param()], json!({ "description": "PNG", "content": { "image/png": { "schema": { "type": "string", "format": "binary" } } } }))) },
            "/api/models/{id}/prototypes/{i}/gaussian.svg": { "get": op("The prototype's action Gaussian N(mu_i, sigma_i) (paper Figures 3, 4, 8); 404 for models that do not sample from per-prototype Gaussians (Shared-PW-Net, gSDE ProtoSAC)", vec![id_param(), index_param()], svg.clone()) },
            "/api/models/{id}/tau.svg": { "get": op("Every prototype's importance, sorted: τ, or ‖W·i‖₂ for a Shared-PW-Net", vec![id_param()], svg.clone()) },
            "/api/models/{id}/explain": { "post": {
                "summary": "Explain up to 1024 states",
                "parameters": [id_param()],
                "requestBody": { "required": true, "content": { "application/json": { "schema": { "type": "object", "required": ["states"], "additionalProperties": false,
                    "properties": { "states": { "type": "array", "minItems": 1, "maxItems": 1024, "items": number_list }, "top": { "type": "integer", "minimum": 1, "maximum": 1048576 } } } } } },
                "responses": merge(json!({ "200": json_ok("One breakdown per state", json!({ "type": "array", "items": { "$ref": "#/components/schemas/Explanation" } })),
                    "413": error_response("Body over 1 MiB, more states than --max-batch-states, or an answer over 8 MiB"), "415": error_response("Not application/json"), "422": error_response("JSON of the wrong shape"), "429": busy() }), errors())
            } },
            "/api/models/{id}/fidelity": { "get": with_busy(op("Fidelity (paper Table 3) with deletion/insertion curves, top-k vs bottom-k gap and the randomisation check", vec![id_param(),
                episodes_param.clone(),
                seed_param.clone()],
                json_ok("Fidelity report", json!({"type": "object"})))) },
            "/api/models/{id}/pruning": { "get": op("The latest finished sweep of the model's current version: points [{removed, kept, mean, std}], removal_order, smallest_kept_95", vec![id_param()], json_ok("Sweep", json!({"type": "object"}))), "post": {
                "summary": "Start a pruning sweep (paper Figure 5): remove the k least important prototypes (smallest τ, or ‖W·i‖₂ for a Shared-PW-Net), evaluate E episodes each",
                "parameters": [id_param()],
                "requestBody": { "required": true, "content": { "application/json": { "schema": { "type": "object", "additionalProperties": false,
                    "properties": { "episodes": { "type": "integer", "minimum": 1, "maximum": 100, "default": 30 }, "seed": { "type": "integer", "minimum": 0, "maximum": 4294967295u64 },
                        "ks": { "type": ["array", "null"], "items": { "type": "integer", "minimum": 0 }, "minItems": 1, "description": "ks to sweep (null or absent: 0 … N−1)" } } } } } },
                "responses": merge(json!({ "202": json_ok("The job (done at once when the same sweep is cached)", json!({ "$ref": "#/components/schemas/Job" })),
                    "413": error_response("Body over 1 MiB"), "415": error_response("Not application/json"), "422": error_response("JSON of the wrong shape"), "429": busy() }), errors())
            } },
            "/api/models/{id}/pruning.svg": { "get": op("The latest finished sweep of the model's current version", vec![id_param()], svg) },
            "/api/jobs/{id}": { "get": op("A job's progress and result", vec![json!({ "name": "id", "in": "path", "required": true, "schema": { "type": "integer", "minimum": 0 } })],
                json_ok("Job", json!({ "$ref": "#/components/schemas/Job" }))),
                "delete": { "summary": "Cancel a queued or running job (a running sweep stops at its next k)", "parameters": [json!({ "name": "id", "in": "path", "required": true, "schema": { "type": "integer", "minimum": 0 } })],
                    "responses": merge(json!({ "202": json_ok("The job, now cancelled", json!({ "$ref": "#/components/schemas/Job" })), "204": { "description": "The job had already ended (done, failed or cancelled); nothing changed" } }), errors()) } }
        },
        "security": [ {}, { "bearer": [] } ]
    });
    let sweeps_path = json!({ "get": op("The sweep directories under the models directory (each holding a sweep.json): their cells grouped as the sweep lists them, with status, latest evaluation and the ids of their loaded models. A sweep.json or evaluations.csv that cannot be read is reported in `error`, never as a failure of this route", vec![],
        json_ok("Sweeps", json!({ "type": "array", "items": { "$ref": "#/components/schemas/Sweep" } }))) });
    let status = json!({ "type": "string", "enum": ["pending", "queued", "running", "done", "failed"] });
    let nullable_string = json!({ "type": ["string", "null"] });
    let latest_eval = json!({ "type": ["object", "null"], "required": ["step", "mean", "std"],
        "properties": { "step": {"type": "integer"}, "mean": {"type": "number"}, "std": {"type": "number"} } });
    let cell_schema = json!({ "type": "object",
        "required": ["name", "env", "algo", "variant", "seed", "dir", "status", "recorded_status", "finished_file", "latest_eval", "latest_eval_source", "error", "models"],
        "properties": { "name": {"type": "string"}, "env": {"type": "string"}, "algo": {"type": "string"}, "variant": {"type": "string"}, "seed": {"type": "integer"},
            "dir": {"type": "string", "description": "The run directory, relative to the sweep directory"},
            "status": merge(status.clone(), json!({ "description": "done once the run directory has finished.json, otherwise sweep.json's status" })),
            "recorded_status": merge(status, json!({ "description": "The status sweep.json records" })),
            "finished_file": {"type": "boolean"}, "depends_on": nullable_string.clone(), "job_id": nullable_string.clone(),
            "attempts": {"type": "integer"}, "exit_code": {"type": ["integer", "null"]}, "started": nullable_string.clone(), "finished": nullable_string.clone(),
            "latest_eval": merge(latest_eval, json!({ "description": "The last complete row of the run's evaluations.csv, else sweep.json's latest_eval" })),
            "latest_eval_source": {"type": ["string", "null"], "enum": ["evaluations.csv", "sweep.json", null]},
            "error": merge(nullable_string.clone(), json!({ "description": "Why the cell's run directory or evaluations.csv could not be read" })),
            "models": { "type": "object", "required": ["final", "best", "checkpoints"], "description": "Ids of the cell's loaded models",
                "properties": { "final": nullable_string.clone(), "best": nullable_string.clone(), "checkpoints": { "type": "array", "items": {"type": "string"}, "description": "By step ascending" } } } } });
    let sweep_schema = json!({ "type": "object", "required": ["dir", "error", "serving_previous", "counts", "cells"],
        "properties": { "dir": {"type": "string", "description": "The sweep directory under the models directory, /-separated; . for the directory itself"},
            "error": merge(nullable_string.clone(), json!({ "description": "Why sweep.json cannot be read now; the cells are then the last version read (serving_previous) or none" })),
            "serving_previous": {"type": "boolean"}, "protosac_version": nullable_string,
            "backend": {"type": ["object", "null"]}, "grid": {"type": ["object", "null"]},
            "counts": { "type": "object", "additionalProperties": {"type": "integer"}, "description": "Cells per status" },
            "cells": { "type": "array", "items": { "$ref": "#/components/schemas/SweepCell" } } } });
    // Added here rather than inside the literal above, which is at json!'s recursion limit.
    doc["paths"]["/api/sweeps"] = sweeps_path;
    doc["components"]["schemas"]["Sweep"] = sweep_schema;
    doc["components"]["schemas"]["SweepCell"] = cell_schema;
    let summary = &mut doc["components"]["schemas"]["ModelSummary"]["properties"];
    summary["sweep"] = json!({ "type": ["string", "null"], "description": "The sweep directory it belongs to (dir in /api/sweeps)" });
    summary["cell"] = json!({ "type": ["string", "null"], "description": "The name of its sweep cell" });
    doc["components"]["schemas"]["Dim"] = dim_schema;
    doc["components"]["schemas"]["EnvMetadata"] = env_metadata_schema;
    doc["paths"]["/assets/{file}"] = assets_path;
    doc["paths"]["/api/models/{id}/fidelity.svg"] = fidelity_svg_path;
    episode_paths(&mut doc);
    doc
}

/// The explained-episode routes (routes/episode.rs) and their schema.
fn episode_paths(doc: &mut Value) {
    let number_list = json!({ "type": "array", "items": { "type": "number" } });
    let nullable_list = json!({ "type": ["array", "null"], "items": { "type": "number" } });
    let seed = json!({ "name": "seed", "in": "query", "required": true, "description": "The episode's reset seed", "schema": { "type": "integer", "minimum": 0, "maximum": 4294967295u64 } });
    let max_steps = json!({ "name": "max_steps", "in": "query", "required": false, "description": "Step budget (default: the env's time limit, at most 2000); an episode cut by it is truncated", "schema": { "type": "integer", "minimum": 1, "maximum": 2000 } });
    let step = json!({ "type": "object", "required": ["t", "state", "action", "reward", "return_so_far", "weights", "most_active", "action_without_most_active"],
        "properties": { "t": {"type": "integer"}, "state": number_list.clone(), "action": merge(number_list, json!({ "description": "The deterministic action in env units" })),
            "reward": {"type": "number"}, "return_so_far": {"type": "number", "description": "Sum of the rewards of steps 0..=t"},
            "weights": merge(nullable_list.clone(), json!({ "description": "P over all prototypes in index order (null for SAC)" })),
            "most_active": {"type": ["integer", "null"]}, "action_without_most_active": nullable_list } });
    let episode = json!({ "type": "object", "required": ["model", "version", "env_id", "seed", "max_steps", "length", "return", "terminated", "truncated", "n_prototypes", "frames", "frame_url", "steps"],
        "properties": { "model": {"type": "string"}, "version": {"type": "integer"}, "env_id": {"type": "string"}, "seed": {"type": "integer"}, "max_steps": {"type": "integer"},
            "length": {"type": "integer"}, "return": {"type": "number"}, "terminated": {"type": "boolean"}, "truncated": {"type": "boolean"}, "n_prototypes": {"type": "integer", "description": "0 for SAC"},
            "frames": {"type": "boolean"}, "frame_url": { "type": ["string", "null"], "description": "The frame route for this episode with a literal {t} for the step" },
            "steps": { "type": "array", "items": { "$ref": "#/components/schemas/EpisodeStep" } } } });
    let t = json!({ "name": "t", "in": "path", "required": true, "description": "The step, then .png (e.g. 12.png)", "schema": { "type": "string", "pattern": "^[0-9]+\\.png$" } });
    let png = json!({ "description": "PNG: the env frame before step t's action (native envs: their renderer; bridged envs: the worker's rgb_array; image observations: the observation)", "content": { "image/png": { "schema": { "type": "string", "format": "binary" } } } });
    doc["components"]["schemas"]["EpisodeStep"] = step;
    doc["components"]["schemas"]["Episode"] = episode;
    doc["paths"]["/api/models/{id}/episode"] = json!({ "get": op("Roll out one deterministic episode (the mean action, as eval) from this seed and explain every step: state, action, reward, return so far, weights P, most active prototype, action without it. Cached per model version, seed and max_steps",
        vec![id_param(), seed.clone(), max_steps.clone()], json_ok("The episode", json!({ "$ref": "#/components/schemas/Episode" }))) });
    doc["paths"]["/api/models/{id}/episode/frames/{t}"] = json!({ "get": op("The env frame at step t of the episode of this seed (and max_steps); 404 when t is past its end",
        vec![id_param(), t, seed, max_steps], png) });
    for path in ["/api/models/{id}/episode", "/api/models/{id}/episode/frames/{t}"] {
        doc["paths"][path]["get"]["responses"]["429"] =
            error_response("The heavy pool and its queue are full (Retry-After says when to ask again)");
    }
}

/// The document, serialised once.
pub fn document() -> &'static str {
    static DOC: OnceLock<String> = OnceLock::new();
    DOC.get_or_init(|| serde_json::to_string_pretty(&build()).expect("static JSON"))
}

/// The paths the document describes (for the test that compares them with the router).
pub fn paths() -> Vec<String> {
    build()["paths"].as_object().map(|m| m.keys().cloned().collect()).unwrap_or_default()
}
