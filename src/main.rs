//! The `nsdp` command line (SPEC 6): parses arguments and reports errors; the library does the work.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = match cli::Cli::try_parse() {
        Ok(args) => args,
        Err(e) if !e.use_stderr() => {
            // --help / --version
            print!("{e}");
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let first = e.to_string().lines().next().unwrap_or("bad usage").trim_start_matches("error: ").to_string();
            eprintln!("nsdp: {first} (see nsdp --help)");
            return ExitCode::from(2);
        }
    };
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("nsdp: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
