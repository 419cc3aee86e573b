//! Durable storage in `--data-dir`: the journal, its snapshots, and its own record layout.

pub mod journal;
pub mod layout;

pub use journal::{Journal, Record, StoreError};
