//! What the teams task needs from the writer, and no more: installing a region merge durably.

use tokio::sync::{mpsc, oneshot};

use crate::operation::command::Command;
use crate::teams::region_merge::{Kind, Merged};

/// A handle on the writer that can only install region merges.
#[derive(Clone, Debug)]
pub struct RegionMergeSender {
    tx: mpsc::Sender<Command>,
}

impl RegionMergeSender {
    pub fn new(tx: mpsc::Sender<Command>) -> Self {
        Self { tx }
    }

    /// Hands `merge` to the writer; the version it was installed as once durable, or `None`
    /// (no longer due, not durable, or the writer is gone).
    pub async fn install(&self, kind: Kind, merge: Merged) -> Option<u64> {
        let (reply, rx) = oneshot::channel();
        let cmd = Command::RegionMerge {
            kind,
            merge: Box::new(merge),
            reply,
        };
        self.tx.send(cmd).await.ok()?;
        rx.await.ok().flatten()
    }
}
