//! `xface-core`: the X-FACE mission daemon on the team leader's mini-PC.
//!
//! It keeps the team's shared picture (map, per-agent scans, the heatmap as the posterior of
//! the team's belief, confirmations), shares the area into one sector per active agent, runs
//! the federation rounds that merge the agents' models, and makes every acknowledged write
//! durable.
//!
//! # Layout
//!
//! Grouped by the data each part serves:
//!
//! - [`app`]: settings to a running core ([`Application`]) and its shutdown.
//! - [`settings`]: flags, `XFACE_*` environment variables and the optional TOML file.
//! - [`api`]: the HTTP face: router and handlers, the one JSON error type, bearer tokens
//!   and the rate bound, `/openapi.json`, the live page's server-sent events, and the limits
//!   the router and the OpenAPI document share.
//! - [`operation`]: the mission's state and the one thread that changes it: the board
//!   (agents, heatmap, confirmations, sectors), federation rounds, the single writer and its
//!   commands, and recovery from the journal.
//! - [`store`]: the append-only journal, snapshots and torn-tail recovery.
//! - [`outputs`]: read-only copies of the picture for other tools: GeoJSON, GPX and KML
//!   exports, the Cursor-on-Target stream, cell outlines and the grid on the globe.
//! - [`teams`]: several teams' cores sharing maps, models and priors over NATS JetStream.
//! - [`security`]: HTTPS and `xface-core init` (a mission's CA, certificates, token file and
//!   agent kits).
//! - [`fieldmap`]: `xface-core map import`: a real area from an OpenStreetMap extract as a
//!   scenario file.
//! - [`metrics`]: the Prometheus registry.
//!
//! One scan's path: `POST /v1/agents/{id}/report` ([`api::router`]) is validated, sent to
//! the [`operation::writer`], folded into the heatmap by
//! [`operation::board::Mission::apply_report`], journaled and synced ([`store`]), and
//! answered with the agent's sector and next target ([`operation::board::Mission::answer`]).

pub mod api;
pub mod app;
pub mod fieldmap;
pub mod metrics;
pub mod operation;
pub mod outputs;
pub mod security;
pub mod settings;
pub mod store;
pub mod teams;

pub use app::{Application, CoreError, init_tracing, shutdown_signal};
