//! The library's own lines on the terminal (notes on stderr, a sweep's progress on stdout),
//! written so that a closed or full stream never panics: `eprintln!` and `println!` panic with
//! "failed printing to stderr/stdout" when the write fails (`2>/dev/full`, `| head`), which is
//! issue 39's family 3. A note that cannot be written is dropped; the command's own result lines
//! (in `main.rs`) carry the write error to the exit code instead.

use std::io::Write;

/// Writes one line to stderr, ignoring a failed write (a note is not the command's result).
pub fn note(args: std::fmt::Arguments) {
    let mut e = std::io::stderr().lock();
    let _ = e.write_fmt(args).and_then(|()| e.write_all(b"\n"));
}

/// Writes one progress line to stdout, ignoring a failed write: a long command (a sweep) keeps
/// its runs going, and its final summary line, written by the CLI, reports the broken stream.
pub fn progress(args: std::fmt::Arguments) {
    let mut o = std::io::stdout().lock();
    let _ = o
        .write_fmt(args)
        .and_then(|()| o.write_all(b"\n"))
        .and_then(|()| o.flush());
}

/// `eprintln!` that never panics: [`note`].
#[macro_export]
macro_rules! note {
    ($($t:tt)*) => { $crate::console::note(format_args!($($t)*)) };
}

/// `println!` that never panics: [`progress`].
#[macro_export]
macro_rules! progress {
    ($($t:tt)*) => { $crate::console::progress(format_args!($($t)*)) };
}
