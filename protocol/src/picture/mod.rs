//! The mission's picture: the grid and map searched, the shared picture of scans and
//! confirmations, the belief that writes its heat, and the assignment that reads it.

pub mod assign;
pub mod belief;
pub mod confirm;
mod connectivity;
pub mod grid;
pub mod map;
pub mod shared;
pub mod terrain;
pub mod urban;

pub use confirm::{ConfirmRule, DEFAULT_CONFIRM_POSTERIOR};
pub use shared::{Picture, ScanEffect, negative_update, positive_update};
