//! Measures the cost of one explanation (compute + JSON) on a checkpoint.
use std::time::Instant;
fn main() {
    let path = std::env::args().nth(1).expect("checkpoint path");
    let model = inspector_explain::Model::load(std::path::Path::new(&path)).unwrap();
    let s = [0.3f32, -0.95, 2.5];
    let n = 200_000;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(inspector_explain::explain(&model, "m0", std::hint::black_box(&s), None).unwrap());
    }
    let compute = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    let e = inspector_explain::explain(&model, "m0", &s, None).unwrap();
    let t = Instant::now();
    let mut bytes = 0;
    for _ in 0..n {
        bytes = std::hint::black_box(serde_json::to_vec(&e).unwrap()).len();
    }
    let json = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    println!("explain {compute:.2} µs, serialise {json:.2} µs ({bytes} bytes)");
}
