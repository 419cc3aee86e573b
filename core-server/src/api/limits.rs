//! What the router enforces and the OpenAPI document states, in one place both read.

/// Most scans one report may carry.
pub const MAX_SCANS_PER_REPORT: usize = 4096;

/// The cookie a browser keeps its viewer token in (an EventSource cannot set headers).
pub const VIEW_COOKIE: &str = "xface_token";
