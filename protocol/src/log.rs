//! Log lines on stderr, each one whole: the roles of a run share one terminal (or one pipe),
//! and Rust's `eprintln!` writes an unbuffered stderr piece by piece, so two processes' lines
//! could interleave mid-line. [`elog!`](crate::elog) formats the line first and hands it to
//! the kernel in one `write` (atomic on a pipe up to `PIPE_BUF`, 4096 bytes on Linux).

use std::fmt;
use std::io::Write;

/// Writes `args` and a newline to stderr in one call; a line that cannot be written is lost
/// (a role must not die because its terminal went away).
pub fn write_line(args: fmt::Arguments<'_>) {
    let mut line = String::with_capacity(160);
    let _ = fmt::write(&mut line, args);
    line.push('\n');
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}

/// `eprintln!` as one whole line ([`write_line`]).
#[macro_export]
macro_rules! elog {
    ($($arg:tt)*) => {
        $crate::log::write_line(format_args!($($arg)*))
    };
}
