//! One-line error messages for the binaries' edge.
//!
//! The crates' errors carry their cause in their own message (so a log line with `%e` is
//! complete) and also expose it as `source()` (so callers can inspect it). Printing the whole
//! chain would then say the cause twice; [`one_line`] prints each message once.

use std::error::Error;

/// `error: cause: cause's cause`, skipping a cause whose text the line already holds.
pub fn one_line(e: &(dyn Error + 'static)) -> String {
    let mut line = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        let text = cause.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        next = cause.source();
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("token file: {0}")]
        Inline(#[from] Inner),
        #[error("cannot start")]
        Context(#[source] Inner),
    }

    #[derive(Debug, thiserror::Error)]
    #[error("tokens.txt:1: too short")]
    struct Inner;

    #[test]
    fn each_message_once() {
        assert_eq!(
            one_line(&Outer::Inline(Inner)),
            "token file: tokens.txt:1: too short"
        );
        assert_eq!(
            one_line(&Outer::Context(Inner)),
            "cannot start: tokens.txt:1: too short"
        );
    }
}
