//! Checkpoint contract: save → load gives identical actions; damaged, foreign, wrong-version
//! and wrong-algo files give an error that names the file and the problem.

use crate::common::torch_rng;
use inspector_core::checkpoint::{self, Algo, Architecture, CheckpointConfig, FORMAT_VERSION};
use inspector_core::envs::make_env;
use inspector_core::eval::{load_policy, Policy, SacPolicy};
use inspector_core::explain::model::Activation;
use inspector_core::hyperparams::SacHyperparams;
use inspector_core::train::SacAgent;
use std::path::Path;
use tch::{Device, Tensor};

fn agent_and_config() -> (SacAgent, CheckpointConfig) {
    tch::manual_seed(7);
    let env = make_env("Pendulum-v1").unwrap();
    let hp = SacHyperparams { net_arch: vec![32, 32], ..SacHyperparams::for_env("Pendulum-v1") };
    let agent = SacAgent::new(3, 1, &hp, None, Device::Cpu).unwrap();
    let config = CheckpointConfig {
        format_version: FORMAT_VERSION,
        algo: Algo::Sac,
        env_id: "Pendulum-v1".into(),
        observation_space: env.observation_space().clone(),
        action_space: env.action_space().clone(),
        architecture: Architecture {
            actor_net_arch: vec![32, 32],
            critic_net_arch: vec![32, 32],
            n_critics: 2,
            activation: Activation::Relu,
            encoder: None,
            action_encoder: None,
            n_prototypes: None,
            latent_dim: None,
            image_encoder: None,
        },
        hyperparams: hp,
        step: 123,
        updates: 23,
        episodes: 1,
        seed: 7,
        ent_coef: agent.ent_coef(),
        created_by: "test".into(),
        sim_eps: None,
        protosac: None,
        distill: None,
        observation_normalization: "none".into(),
        evaluation: None,
        train_seconds: None,
        train_cpu: None,
    };
    (agent, config)
}

fn save(dir: &Path, name: &str, agent: &SacAgent, config: &CheckpointConfig) -> std::path::PathBuf {
    let p = dir.join(name);
    checkpoint::save(&p, &agent.state_dict(), config).unwrap();
    p
}

#[test]
fn round_trip_gives_identical_actions() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let (agent, config) = agent_and_config();
    let path = save(dir.path(), "a.safetensors", &agent, &config);
    let policy = SacPolicy::load(&path, Device::Cpu).unwrap();
    assert_eq!(policy.config, config);
    let obs: Vec<f32> = (0..30).map(|i| ((i as f32) * 0.37).sin() * 2.0).collect();
    let loaded = policy.deterministic_actions(&obs, 10);
    let direct = agent.act(&Tensor::from_slice(&obs).view([10, 3]), true);
    let direct = Vec::<f32>::try_from(direct.flatten(0, -1)).unwrap();
    assert_eq!(loaded, direct, "loaded policy must act exactly as the saved agent");

    // A full agent restores every tensor, critics and α included.
    let (mut other, _) = {
        tch::manual_seed(99);
        agent_and_config()
    };
    let (_, tensors) = checkpoint::load(&path).unwrap();
    other.load_state_dict(&tensors).unwrap();
    for ((n1, t1), (n2, t2)) in agent.state_dict().iter().zip(other.state_dict().iter()) {
        assert_eq!(n1, n2);
        assert!(t1.equal(t2), "tensor {n1} differs after load");
    }
    // The SB3 names of the contract are there.
    for name in [
        "actor.latent_pi.0.weight",
        "actor.mu.weight",
        "actor.log_std.bias",
        "critic.qf1.4.weight",
        "critic_target.qf0.0.bias",
        "log_ent_coef",
    ] {
        assert!(tensors.tensors.contains_key(name), "missing {name}");
    }
    assert_eq!(tensors.get("critic.qf0.0.weight").unwrap().size(), vec![32, 4]);
}

fn load_err(path: &Path) -> String {
    match load_policy(path, Device::Cpu) {
        Ok(_) => panic!("{} loaded but should not", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn damaged_and_foreign_files_give_clear_errors() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let (agent, config) = agent_and_config();
    let good = save(dir.path(), "good.safetensors", &agent, &config);
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.path().join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let e = load_err(&truncated);
    assert!(e.contains("truncated.safetensors") && e.contains("shorter than its header says"), "{e}");

    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"this is not a checkpoint at all").unwrap();
    let e = load_err(&garbage);
    assert!(e.contains("garbage.safetensors") && e.contains("not a readable safetensors"), "{e}");

    let empty = dir.path().join("empty.safetensors");
    std::fs::write(&empty, b"").unwrap();
    assert!(load_err(&empty).contains("empty.safetensors"));

    let missing = dir.path().join("missing.safetensors");
    let e = load_err(&missing);
    assert!(e.contains("missing.safetensors") && e.contains("No such file"), "{e}");

    let v2 =
        save(dir.path(), "v2.safetensors", &agent, &CheckpointConfig { format_version: 2, ..config.clone() });
    let e = load_err(&v2);
    assert!(e.contains("v2.safetensors") && e.contains("format version 2"), "{e}");

    // An algorithm this build does not know (the config's `"algo":"sac"`, same length, in the
    // header): the schema refuses it and names it.
    let mut bytes = std::fs::read(save(dir.path(), "sac.safetensors", &agent, &config)).unwrap();
    let at = bytes.windows(14).position(|w| w == b"\\\"algo\\\":\\\"sac").expect("the algo in the header");
    bytes[at + 11..at + 14].copy_from_slice(b"ppo");
    let other_algo = dir.path().join("algo.safetensors");
    std::fs::write(&other_algo, bytes).unwrap();
    let e = load_err(&other_algo);
    assert!(e.contains("algo.safetensors") && e.contains("unknown variant `ppo`"), "{e}");
    // A known algorithm the caller cannot run.
    let proto = save(
        dir.path(),
        "proto.safetensors",
        &agent,
        &CheckpointConfig { algo: Algo::ProtoSac, ..config.clone() },
    );
    let e = match SacPolicy::load(&proto, Device::Cpu) {
        Ok(_) => panic!("loaded"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("is a `protosac` checkpoint; expected sac"), "{e}");

    // Right header, wrong shapes: a bigger network's tensors under the same names.
    let wrong_arch = CheckpointConfig {
        architecture: Architecture { actor_net_arch: vec![64, 64], ..config.architecture.clone() },
        ..config.clone()
    };
    let wrong = save(dir.path(), "shape.safetensors", &agent, &wrong_arch);
    let e = load_err(&wrong);
    assert!(e.contains("shape.safetensors") && e.contains("shape"), "{e}");

    // A file without the tensor the policy needs.
    let partial = dir.path().join("partial.safetensors");
    let some: Vec<_> = agent.state_dict().into_iter().filter(|(n, _)| n != "actor.mu.weight").collect();
    checkpoint::save(&partial, &some, &config).unwrap();
    let e = load_err(&partial);
    assert!(e.contains("missing tensor `actor.mu.weight`"), "{e}");
}

#[test]
fn atomic_write_leaves_no_temp_files() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let (agent, config) = agent_and_config();
    save(dir.path(), "x.safetensors", &agent, &config);
    save(dir.path(), "x.safetensors", &agent, &config);
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["x.safetensors".to_string()]);
}
