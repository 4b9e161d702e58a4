//! Integration tests of the torch-free explanation crate, one test binary (as ripgrep does):
//! the metrics (fidelity, deletion/insertion curves, the randomisation check, pruning) against
//! values derived by hand on a tiny model whose answer is known, and on a trained fixture.

mod common;

mod curves;
mod fidelity;
mod pruning;
