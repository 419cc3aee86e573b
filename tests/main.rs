//! X-FACE end-to-end tests: one binary, one module per area.

mod browser;
mod eval_cli;
mod mission;
mod tak;
mod teams;
mod truth;
