//! A real area as a scenario: `xface-core map import` reads an OpenStreetMap extract (PBF or
//! XML) and writes a scenario file (`map = "grid"`) that every tool loads as it loads a
//! generated one.
//!
//! [`osm`] reads what can matter and drops the rest; [`tags`] reads damage, use and floors into
//! the expected people trapped per building; [`raster`] lays it all on the grid (the core's
//! own geographic frame, cell (0, 0)'s north-west corner at the bbox's north-west corner);
//! [`output`] writes the scenario and the one-line JSON summary; [`cli`] is the command
//! line and the import it runs. The scenario's `[truth]`
//! places the simulated survivors by the same occupancy (`kind = "occupancy"`), so an
//! evaluation on an imported area is searched as a team would expect it to be.

pub mod cli;
pub mod error;
pub mod osm;
pub mod output;
pub mod raster;
pub mod tags;

#[cfg(test)]
mod tests;

pub use cli::{ImportCli, Imported};
pub use error::ImportError;
pub use output::Agents;
