//! The Gymnasium reference fixture written by `scripts/gym_parity_fixture.py`, shared by the
//! parity and render tests.

// Each test binary uses a different part of this module.
#![allow(dead_code)]

use std::path::PathBuf;

use serde::Deserialize;

#[derive(Deserialize)]
pub struct Fixture {
    pub gymnasium_version: String,
    pub cases: Vec<Case>,
    pub renders: Vec<Render>,
}

/// One episode replayed from an explicit initial state.
#[derive(Deserialize)]
pub struct Case {
    pub env_id: String,
    pub name: String,
    pub initial_state: Vec<f64>,
    pub initial_obs: Vec<f32>,
    pub actions: Vec<Vec<f32>>,
    pub obs: Vec<Vec<f32>>,
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
}

/// One `rgb_array` frame saved as a PNG.
#[derive(Clone, Deserialize)]
pub struct Render {
    pub env_id: String,
    pub state: Vec<f64>,
    pub last_u: Option<f32>,
    pub file: String,
}

pub fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

pub fn load() -> Fixture {
    let path = fixture_dir().join("gym_parity.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!("{}: {e} (regenerate with scripts/gym_parity_fixture.py)", path.display())
    });
    let fixture: Fixture = serde_json::from_str(&text).expect("malformed gym_parity.json");
    assert_eq!(fixture.gymnasium_version, "1.4.0");
    fixture
}
