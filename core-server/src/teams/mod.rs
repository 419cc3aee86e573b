//! Many teams, one picture: cores sharing maps, models and priors over NATS JetStream.

pub mod config;
pub mod fold;
pub mod link;
pub mod messages;
pub mod recovery;
pub mod region_merge;
pub mod region_models;
pub mod roster;

pub use config::{REMOTE_SEAT_TTL, TeamsConfig};
pub use link::spawn;
pub use recovery::SOURCE_SILENT;
pub use roster::Roster;
