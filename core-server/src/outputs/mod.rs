//! Read-only copies of the mission picture for other tools: exports, CoT, outlines, geography.

pub mod cot;
pub mod export;
pub mod geo;
pub mod outline;
pub mod view;
