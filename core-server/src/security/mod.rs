//! Who may talk to the core: HTTPS, and the provisioning of a mission's keys and agent kits.

pub mod provision;
pub mod tls;
