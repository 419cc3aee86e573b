//! X-FACE end-to-end tests: one binary, one module per area.

mod browser;
mod chaos;
mod compat;
mod eval_cli;
mod gps;
mod mission;
mod responder;
mod tak;
mod teams;
mod tls;
mod truth;
