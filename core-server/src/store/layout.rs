//! The journal's own record types: what replay needs, laid out for postcard, apart from the
//! wire types.
//!
//! Postcard is not self-describing: the bytes of a record are its fields in declaration order.
//! When records held wire types (`ReportRequest` inside [`Record::Report`]), any field added to
//! the JSON API (a new optional request field, say) silently changed the journal's layout, and
//! a core reading an older data dir would decode garbage or refuse it. These types change only
//! when the journal needs it, by a deliberate edit that bumps [`super::journal::FORMAT`]; the golden
//! bytes in the tests below fail on any other change. They convert to and from the board's own
//! types (`crate::operation::exchange`, explicit `From` impls), which replay applies as the
//! live path does: no wire type is rebuilt to replay a record.
//!
//! [`Record::Report`]: super::Record::Report

use serde::{Deserialize, Serialize};
use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;

use crate::operation::exchange::{Actor, AgentReport, Scan, Verdict};
use crate::operation::federation::RegionInput;

/// A grid cell as stored: two coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StoredCell {
    pub x: u16,
    pub y: u16,
}

impl From<Cell> for StoredCell {
    fn from(c: Cell) -> Self {
        Self { x: c.x, y: c.y }
    }
}

impl From<StoredCell> for Cell {
    fn from(c: StoredCell) -> Self {
        Cell::new(c.x, c.y)
    }
}

/// An agent kind as stored (the variant index); new kinds are appended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StoredKind {
    Responder,
    Drone,
    Robot,
}

impl From<AgentKind> for StoredKind {
    fn from(k: AgentKind) -> Self {
        match k {
            AgentKind::Responder => Self::Responder,
            AgentKind::Drone => Self::Drone,
            AgentKind::Robot => Self::Robot,
        }
    }
}

impl From<StoredKind> for AgentKind {
    fn from(k: StoredKind) -> Self {
        match k {
            StoredKind::Responder => Self::Responder,
            StoredKind::Drone => Self::Drone,
            StoredKind::Robot => Self::Robot,
        }
    }
}

/// One scan of a stored report.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StoredScan {
    pub cell: StoredCell,
    pub detected: bool,
}

/// An applied report as replay needs it. Left out on purpose: `known_version` and
/// `known_sector`, which only shape the answer (already sent), never the state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredReport {
    pub seq: u64,
    pub step: u64,
    pub position: StoredCell,
    pub battery: f64,
    pub scans: Vec<StoredScan>,
}

impl From<AgentReport> for StoredReport {
    fn from(r: AgentReport) -> Self {
        Self {
            seq: r.seq,
            step: r.step,
            position: r.position.into(),
            battery: r.battery,
            scans: r
                .scans
                .into_iter()
                .map(|s| StoredScan {
                    cell: s.cell.into(),
                    detected: s.detected,
                })
                .collect(),
        }
    }
}

impl From<StoredReport> for AgentReport {
    fn from(r: StoredReport) -> Self {
        Self {
            seq: r.seq,
            step: r.step,
            position: r.position.into(),
            battery: r.battery,
            scans: r
                .scans
                .into_iter()
                .map(|s| Scan {
                    cell: s.cell.into(),
                    detected: s.detected,
                })
                .collect(),
        }
    }
}

/// One team's model as a region merge took it in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredRegionInput {
    pub team: String,
    pub version: u64,
    pub samples: u64,
    pub reliability: f64,
}

impl From<RegionInput> for StoredRegionInput {
    fn from(r: RegionInput) -> Self {
        Self {
            team: r.team,
            version: r.version,
            samples: r.samples,
            reliability: r.reliability,
        }
    }
}

impl From<StoredRegionInput> for RegionInput {
    fn from(r: StoredRegionInput) -> Self {
        Self {
            team: r.team,
            version: r.version,
            samples: r.samples,
            reliability: r.reliability,
        }
    }
}

/// A verdict as stored (the variant index).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StoredVerdict {
    Verified,
    Rejected,
}

impl From<Verdict> for StoredVerdict {
    fn from(v: Verdict) -> Self {
        match v {
            Verdict::Verified => Self::Verified,
            Verdict::Rejected => Self::Rejected,
        }
    }
}

impl From<StoredVerdict> for Verdict {
    fn from(v: StoredVerdict) -> Self {
        match v {
            StoredVerdict::Verified => Self::Verified,
            StoredVerdict::Rejected => Self::Rejected,
        }
    }
}

/// Who acted, as stored; new kinds of actor are appended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StoredActor {
    Commander,
    Agent(u32),
    Core,
}

impl From<Actor> for StoredActor {
    fn from(a: Actor) -> Self {
        match a {
            Actor::Commander => Self::Commander,
            Actor::Agent(id) => Self::Agent(id),
            Actor::Core => Self::Core,
        }
    }
}

impl From<StoredActor> for Actor {
    fn from(a: StoredActor) -> Self {
        match a {
            StoredActor::Commander => Self::Commander,
            StoredActor::Agent(id) => Self::Agent(id),
            StoredActor::Core => Self::Core,
        }
    }
}

#[cfg(test)]
mod tests;
