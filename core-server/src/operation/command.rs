//! What the writer executes: the commands that handlers and the teams task send it, and the
//! typed refusals it answers with (the API layer maps them to a status and a JSON body).

use tokio::sync::oneshot;
use xface_protocol::wire::UploadResponse;

use crate::operation::board::WordError;
use crate::operation::exchange::{
    AgentReport, FieldWord, Held, JoinAnswer, Joining, ReportAnswer, VerdictAnswer, VerdictOrder,
};

use crate::operation::federation::{Decoded, UploadError};
use crate::teams::region_merge::{Kind, Merged};

/// Why the writer refused a command.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A report from an agent that never joined.
    #[error("agent {0} has not joined")]
    UnknownAgent(u32),
    /// An upload the open round does not admit.
    #[error(transparent)]
    Upload(#[from] UploadError),
    /// A verdict the mission refuses (no such find, already verified, not a free cell).
    #[error(transparent)]
    Word(WordError),
    /// The batch could not be made durable: nothing of it counts, the agent resends.
    #[error("journal write failed")]
    NotDurable,
}

/// Where the writer sends its answer, once it is durable.
pub type Reply<T> = oneshot::Sender<Result<T, WriteError>>;

/// A request for a state change.
#[derive(Debug)]
pub enum Command {
    Join {
        id: u32,
        joining: Joining,
        reply: Reply<JoinAnswer>,
    },
    Report {
        id: u32,
        report: AgentReport,
        held: Held,
        reply: Reply<ReportAnswer>,
    },
    Upload {
        id: u32,
        decoded: Box<Decoded>,
        body: Vec<u8>,
        reply: Reply<UploadResponse>,
    },
    /// Install a region merge of the teams' models or priors ([`crate::teams::region_merge`]),
    /// as the next global version or the belief's anchor, if it is still due; answers the
    /// version it was installed as, or `None`.
    RegionMerge {
        kind: Kind,
        merge: Box<Merged>,
        reply: oneshot::Sender<Option<u64>>,
    },
    /// A person's verdict on a find.
    Verdict {
        order: VerdictOrder,
        reply: Reply<VerdictAnswer>,
    },
    /// A responder's word on a cell (searched, can't reach); answers whether it changed
    /// anything.
    Word {
        agent: u32,
        cell: xface_protocol::picture::grid::Cell,
        word: FieldWord,
        reply: Reply<bool>,
    },
    /// Periodic upkeep: lost agents, sector refresh, round deadlines.
    Tick,
    /// Write a final snapshot and stop.
    Shutdown { done: oneshot::Sender<()> },
}
