//! The mission picture as a Cursor-on-Target (CoT) stream, for TAK servers and clients
//! (`--cot-url tcp://HOST:PORT|udp://HOST:PORT`, needs the scenario's `[geo]`).
//!
//! Three layers, each testable alone:
//!
//! - pure builders ([`agent_event`], [`survivor_event`], [`sector_event`], [`delete_event`])
//!   that turn one piece of a [`MissionView`](crate::outputs::view::MissionView) into one CoT 2.0 `<event>` (XML written and
//!   escaped by `quick-xml`);
//! - a planner that decides, per captured view, what is worth sending: agents that changed
//!   (or every [`AGENT_REFRESH_MS`] anyway, so a TAK map never shows a live agent stale),
//!   newly confirmed survivors (and all of them every [`SURVIVOR_REFRESH_MS`], for late
//!   joiners), sectors that changed (or every [`SECTOR_REFRESH_MS`]), and deletions of
//!   sector polygons that no longer exist;
//! - the stream ([`spawn`]): a producer that captures the view every period under the state
//!   lock (briefly, never across an await) and puts events in a bounded queue with
//!   `try_send`, and a sender that owns the link. The report path never waits on TAK: a full
//!   queue drops events (counted in `cot_dropped`) and the next refresh carries the picture
//!   again, since every event is a complete, idempotent description of its object.
//!
//! The TCP sender reconnects with exponential backoff (0.5 s doubling to 30 s, reset once a
//! connection has carried an event) and logs one warning per outage, not per event. The UDP
//! sender sends each event as one datagram; it never joins or picks a multicast group by
//! itself (a multicast address given in the URL is the operator's choice).

mod event;
mod planner;
mod stream;
mod target;
#[cfg(test)]
mod tests;

pub use event::*;
pub use planner::*;
pub use stream::*;
pub use target::*;
