//! Integration tests of `xface-core`: real servers on `127.0.0.1:0`, real HTTP.
//!
//! One test binary (modules below) to keep link time low.

#![allow(clippy::unwrap_used)]

mod api;
#[path = "../disk_fault.rs"]
mod disk_fault;
mod federation;
mod field;
mod geo_reference;
mod harness;
#[path = "../kit.rs"]
mod kit;
mod live;
mod persistence;
mod positions;
mod provision;
mod tls;
