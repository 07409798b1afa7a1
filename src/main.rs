//! The `nsdp` command line (SPEC 6): parses arguments and reports errors; the library does the work.

mod cli;

use std::any::Any;
use std::panic::{Location, UnwindSafe};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;

/// Exit status of an internal failure (SPEC 6), a panic included.
const INTERNAL_FAILURE: u8 = 1;

fn main() -> ExitCode {
    std::panic::set_hook(Box::new(|info| report_panic(info.payload(), info.location())));
    ExitCode::from(exit_status_catching_panics(run))
}

fn run() -> u8 {
    let args = match cli::Cli::try_parse() {
        Ok(args) => args,
        Err(e) if !e.use_stderr() => {
            // --help / --version
            print!("{e}");
            return 0;
        }
        Err(e) => {
            let first = e.to_string().lines().next().unwrap_or("bad usage").trim_start_matches("error: ").to_string();
            eprintln!("nsdp: {first} (see nsdp --help)");
            return 2;
        }
    };
    match cli::run(args) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("nsdp: {e}");
            e.exit_code() as u8
        }
    }
}

/// `f`'s exit status, or [`INTERNAL_FAILURE`] when it panics (on this thread or in a rayon worker, whose
/// panics rayon re-raises here).
fn exit_status_catching_panics(f: impl FnOnce() -> u8 + UnwindSafe) -> u8 {
    std::panic::catch_unwind(f).unwrap_or(INTERNAL_FAILURE)
}

/// The panic hook: one line on stderr for the first panic (workers that panic together print nothing more).
fn report_panic(payload: &(dyn Any + Send), location: Option<&Location>) {
    static REPORTED: AtomicBool = AtomicBool::new(false);
    if !REPORTED.swap(true, Ordering::SeqCst) {
        eprintln!("{}", internal_error_line(payload, location));
    }
}

/// `nsdp: internal error: MESSAGE (at FILE:LINE); please report it`, on one line whatever the message holds.
fn internal_error_line(payload: &(dyn Any + Send), location: Option<&Location>) -> String {
    let message = match (payload.downcast_ref::<&str>(), payload.downcast_ref::<String>()) {
        (Some(s), _) => s.to_string(),
        (None, Some(s)) => s.clone(),
        (None, None) => "a panic without a message".to_string(),
    };
    let message = message.split_whitespace().collect::<Vec<_>>().join(" ");
    let at = location.map(|l| format!(" (at {}:{})", l.file(), l.line())).unwrap_or_default();
    format!("nsdp: internal error: {message}{at}; please report it")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_is_internal_failure_exit_1() {
        assert_eq!(exit_status_catching_panics(|| panic!("index out of bounds")), 1);
        assert_eq!(exit_status_catching_panics(|| 2), 2);
        // A panic in a worker thread reaches the caller too.
        let worker = || {
            rayon::scope(|s| s.spawn(|_| panic!("in a worker")));
            0
        };
        assert_eq!(exit_status_catching_panics(worker), 1);
    }

    #[test]
    fn the_panic_line_is_one_line_with_message_and_place() {
        let at = Location::caller();
        let line = internal_error_line(&"bad\nshape  here", Some(at));
        assert_eq!(
            line,
            format!("nsdp: internal error: bad shape here (at {}:{}); please report it", at.file(), at.line())
        );
        assert_eq!(internal_error_line(&String::from("owned"), None), "nsdp: internal error: owned; please report it");
        assert_eq!(
            internal_error_line(&42u32, None),
            "nsdp: internal error: a panic without a message; please report it"
        );
    }
}
