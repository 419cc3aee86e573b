//! `xface-protocol`: everything the X-FACE core and its agents must agree on.
//!
//! # Layout
//!
//! - [`grid`]: cells, directions, actions, Manhattan footprints.
//! - [`scenario`]: scenario files (TOML), ranges for training, validation with file/field/line
//!   errors.
//! - [`urban`]: the `map = "urban"` generator (buildings on a street grid, rubble at their
//!   edges) and the dense-rubble test.
//! - [`map`]: the map (size, obstacles, base) derived from a scenario and a seed, identically on
//!   the core and in the simulated world. Survivors are not here: only `xface-scenarios` knows
//!   them.
//! - [`picture`]: the shared mission picture (heatmap, scan counts, pending detections,
//!   confirmations) and the Bayesian scan update every component applies.
//! - [`assign`]: sectors and next targets, identical on the core and offline.
//! - [`belief`]: the team's belief: calibrated sensor model, learned survivor prior, posterior heat.
//! - [`params`]: the dueling network's parameter layout as named tensors.
//! - [`wire`]: the JSON bodies of the core's HTTP API (join, report, status, coverage, errors).
//! - [`seed`]: named seed streams, so map, survivors and sensing never share randomness.
//! - [`codec`]: the one postcard call site and the framing (magic, version, length, CRC32) of
//!   every binary message.
//! - [`quant`]: f32 passthrough, affine b-bit quantization per tensor or per row, bit packing.
//! - [`aasq`]: Eq. 4 bit allocation and the sliding window of layer outputs behind sigma_j.
//! - [`model`]: the `.xfm` model file (architecture, quantized tensors, metadata).
//! - [`aggregate`]: reliability weights, Eq. 3 and robust alternatives, upload validation.
//! - [`envelope`]: the binary upload envelope agents POST to the core.
//!
//! This crate does no IO beyond decoding bytes and strings handed to it.

pub mod aasq;
pub mod aggregate;
pub mod assign;
pub mod belief;
pub mod codec;
mod connectivity;
pub mod envelope;
pub mod errors;
pub mod grid;
pub mod map;
pub mod model;
pub mod params;
pub mod picture;
pub mod quant;
pub mod scenario;
pub mod seed;
pub mod urban;
pub mod wire;
