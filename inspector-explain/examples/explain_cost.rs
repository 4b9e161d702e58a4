//! Measures the cost of one explanation on a checkpoint: the computation, serde's JSON of the
//! `Explanation`, and the server's direct JSON writer (`JsonExplainer`).
//! `cargo run --release -p inspector-explain --example explain_cost -- CHECKPOINT`
use inspector_explain::breakdown_json::JsonExplainer;
use std::time::Instant;

fn per_call(n: usize, mut f: impl FnMut()) -> f64 {
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    t.elapsed().as_secs_f64() / n as f64 * 1e6
}

fn main() {
    let path = std::env::args().nth(1).expect("usage: explain_cost CHECKPOINT");
    let model = inspector_explain::Model::load(std::path::Path::new(&path)).unwrap();
    let s = [0.3f32, -0.95, 2.5];
    let n = 100_000;
    let compute = per_call(n, || {
        std::hint::black_box(
            inspector_explain::explain(&model, "m0", std::hint::black_box(&s), None).unwrap(),
        );
    });
    let e = inspector_explain::explain(&model, "m0", &s, None).unwrap();
    let serde = per_call(n, || {
        std::hint::black_box(serde_json::to_vec(&e).unwrap());
    });
    let fast = JsonExplainer::new(&model, "m0");
    let mut bytes = 0;
    let direct = per_call(n, || {
        let mut out = Vec::with_capacity(8 << 10);
        fast.write(&model, "m0", std::hint::black_box(&s), None, &mut out).unwrap();
        bytes = std::hint::black_box(out).len();
    });
    let forward = match &model.net {
        inspector_explain::model::Net::Proto(net) => per_call(n, || {
            std::hint::black_box(net.latent(std::hint::black_box(&s)));
        }),
        inspector_explain::model::Net::Sac(net) => per_call(n, || {
            std::hint::black_box(net.forward(std::hint::black_box(&s)));
        }),
    };
    println!("encoder forward {forward:.2} µs | explain() {compute:.2} µs + serde JSON {serde:.2} µs | direct writer (compute + JSON) {direct:.2} µs, {bytes} bytes");
}
