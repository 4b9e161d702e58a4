//! The environments a checkpoint may name (`config.env_id`) and the sizes of their observation
//! and action vectors, so that a checkpoint whose spaces cannot belong to its env is refused at
//! load rather than explained. The sizes are Gymnasium 1.4.0's (`gym.make(id)`, flattened
//! observation and action shapes, measured with the project's venv); the native envs
//! (inspector-envs) match them.

/// (env id, observation values, action values).
pub const KNOWN_ENVS: [(&str, usize, usize); 27] = [
    ("Pendulum-v1", 3, 1),
    ("MountainCarContinuous-v0", 2, 1),
    ("LunarLanderContinuous-v3", 8, 2),
    ("BipedalWalker-v3", 24, 4),
    ("BipedalWalkerHardcore-v3", 24, 4),
    ("CarRacing-v3", 96 * 96 * 3, 3),
    ("InvertedPendulum-v5", 4, 1),
    ("InvertedDoublePendulum-v5", 9, 1),
    ("Hopper-v5", 11, 3),
    ("HalfCheetah-v5", 17, 6),
    ("Walker2d-v5", 17, 6),
    ("Ant-v5", 105, 8),
    ("Humanoid-v5", 348, 17),
    ("HumanoidStandup-v5", 348, 17),
    ("Reacher-v5", 10, 2),
    ("Swimmer-v5", 8, 2),
    ("Pusher-v5", 23, 7),
    ("InvertedPendulum-v4", 4, 1),
    ("InvertedDoublePendulum-v4", 11, 1),
    ("Hopper-v4", 11, 3),
    ("HalfCheetah-v4", 17, 6),
    ("Walker2d-v4", 17, 6),
    ("Ant-v4", 27, 8),
    ("Humanoid-v4", 376, 17),
    ("HumanoidStandup-v4", 376, 17),
    ("Reacher-v4", 11, 2),
    ("Swimmer-v4", 8, 2),
];

/// The prefix that runs a native env through the Gymnasium bridge (`gym:Pendulum-v1`); the
/// spaces are the same.
const BRIDGE_PREFIX: &str = "gym:";

/// (observation values, action values) of `env_id`, or None for an id not listed.
pub fn dims(env_id: &str) -> Option<(usize, usize)> {
    let id = env_id.strip_prefix(BRIDGE_PREFIX).unwrap_or(env_id);
    KNOWN_ENVS.iter().find(|(k, _, _)| *k == id).map(|&(_, o, a)| (o, a))
}

/// The known ids, for messages.
pub fn known_ids() -> String {
    KNOWN_ENVS.iter().map(|(k, _, _)| *k).collect::<Vec<_>>().join(", ")
}
