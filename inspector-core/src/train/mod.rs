//! Training: the replay buffer, the optimisers, the SAC agent's update and the loop that
//! collects experience and calls it (SB3 `OffPolicyAlgorithm.learn` semantics).

pub mod adam;
pub mod agent;
pub mod bellman;
pub mod distill;
pub mod entropy;
pub mod evaluation;
pub mod flat_adam;
pub mod protosac;
pub mod prototypes;
pub mod replay_buffer;
pub mod sac;
pub mod trainer;
pub(crate) mod two_thread;

pub use agent::{Agent, AgentEvent, PrototypeChange, PrototypeContext, PrototypeSnapshot, UpdateStats};
pub use distill::{distill, DistillHyperparams, DistillOptions, DistillSummary};
pub use protosac::ProtoSacAgent;
pub use replay_buffer::{Batch, ReplayBuffer};
pub use sac::SacAgent;
pub use trainer::{
    checkpoint_config, make_agent, train, TrainCallback, TrainOptions, TrainProgress, TrainSummary,
    EVAL_SEED_OFFSET,
};
