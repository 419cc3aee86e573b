//! The mission's state and the one writer that changes it: board, federation, recovery.

pub mod board;
pub mod command;
pub mod exchange;
pub mod federation;
pub mod positions;
pub mod region_sender;
pub mod state;
pub mod writer;
