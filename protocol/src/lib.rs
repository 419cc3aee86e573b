//! `xface-protocol`: everything the X-FACE core and its agents must agree on.
//!
//! # Layout
//!
//! Two groups, by the data they serve, and the files both read:
//!
//! - [`picture`]: the mission's picture. [`picture::grid`] (cells, directions, actions,
//!   footprints), [`picture::map`] and [`picture::urban`] (the map derived from a scenario and
//!   a seed, identically on the core and in the simulated world; survivors are not here: only
//!   `xface-scenarios` knows them), [`picture::shared`] (the shared picture: heat, scan
//!   counts, confirmations, the confirmation rule), [`picture::belief`] (the calibrated sensor
//!   model and learned survivor prior that write the heat) and [`picture::assign`] (sectors
//!   and next targets, identical on the core and offline).
//! - [`model`]: the model's life. [`model::params`] (the dueling network's layout as named
//!   tensors), [`model::quant`] and [`model::aasq`] (quantizers, Eq. 4 bit allocation),
//!   [`model::file`] (the `.xfm` file), [`model::envelope`] (the binary upload) and
//!   [`model::aggregate`] (reliability weights, Eq. 3 and robust alternatives).
//! - [`geo`]: the grid on the globe (`[geo]`: cells to WGS84 and back), so the core's outputs
//!   and an agent reading GPS map positions the same way.
//! - [`scenario`]: scenario files (TOML), ranges for training, validation with file, field
//!   and line in every error.
//! - [`wire`]: the JSON bodies of the core's HTTP API (join, report, status, coverage, errors).
//! - [`codec`]: the one postcard call site and the framing (magic, version, length, CRC32) of
//!   every binary message.
//! - [`seed`]: named seed streams, so map, survivors and sensing never share randomness.
//! - [`errors`]: the validation errors that cross the crate's edge.
//!
//! This crate does no IO beyond decoding bytes and strings handed to it.

pub mod codec;
pub mod errors;
pub mod geo;
pub mod model;
pub mod picture;
pub mod scenario;
pub mod seed;
pub mod wire;
