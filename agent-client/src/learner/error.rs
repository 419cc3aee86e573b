//! [`LearnerError`]: why a learner operation was refused, shared by the net, the replay
//! buffer and the learner.

use thiserror::Error;
use xface_protocol::model::params::LayoutError;

/// Why a learner operation was refused.
#[derive(Debug, Error, PartialEq)]
pub enum LearnerError {
    #[error("invalid network spec: {0}")]
    InvalidSpec(String),
    #[error("invalid learner config: {0}")]
    InvalidConfig(String),
    #[error("state has {got} values, the network expects {expected}")]
    StateLen { expected: usize, got: usize },
    #[error("action {action} out of range: the network has {actions} actions")]
    Action { action: usize, actions: usize },
    #[error("batch of {got} transitions, the learner is configured for {expected}")]
    BatchLen { expected: usize, got: usize },
    #[error("parameter set does not fit the network: {0}")]
    Layout(#[from] LayoutError),
    #[error("parameter tensor `{name}` holds a non-finite value")]
    NonFinite { name: String },
}
