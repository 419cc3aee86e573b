//! A journal disk that fails for a while, without root: the core runs with SIGXFSZ ignored
//! (inherited through exec), so a file-size limit set from outside with `prlimit` makes its
//! next journal write fail with EFBIG, as a full disk fails with ENOSPC, instead of killing
//! it. Included by `#[path]` in the core's tests and the end-to-end tests (one copy).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// `cmd` run through `sh -c "trap '' XFSZ; exec ..."`: the child's pid is the program's.
pub fn ignoring_xfsz(cmd: &Command) -> Command {
    let mut sh = Command::new("sh");
    sh.arg("-c")
        .arg("trap '' XFSZ; exec \"$0\" \"$@\"")
        .arg(cmd.get_program())
        .args(cmd.get_args());
    sh
}

/// Sets the soft file-size limit of the running process `pid` (`None` lifts it), as an
/// operator's `prlimit` would.
pub fn limit_file_size(pid: u32, bytes: Option<u64>) {
    let soft = bytes.map_or("unlimited".to_string(), |b| b.to_string());
    let status = Command::new("prlimit")
        .arg(format!("--pid={pid}"))
        .arg(format!("--fsize={soft}:unlimited"))
        .status()
        .expect("prlimit (util-linux) runs");
    assert!(status.success(), "prlimit --fsize={soft}");
}

/// Size of the newest journal segment in the data dir `data`: the one appends go to.
pub fn journal_bytes(data: &Path) -> u64 {
    let mut segments: Vec<PathBuf> = std::fs::read_dir(data)
        .expect("the core's data dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("journal-"))
        })
        .collect();
    segments.sort();
    let last = segments.last().expect("a journal segment");
    std::fs::metadata(last).expect("segment metadata").len()
}
