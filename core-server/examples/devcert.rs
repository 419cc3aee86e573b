//! A throwaway mission kit for development and tests, in the layout of
//! `xface-core init --out DIR --agents N [--san HOST_OR_IP,...]` (DESIGN.md), for a build
//! that does not have `init` yet:
//!
//! `cargo run -p xface-core --example devcert -- --out DIR --agents 8 && KIT=DIR deploy/mission.sh`
//!
//! Not for missions: see `tests/kit.rs`.

use std::path::PathBuf;

use clap::Parser;

#[path = "../tests/kit.rs"]
mod kit;

#[derive(Debug, Parser)]
#[command(about = "A throwaway mission kit (CA, core certificate, tokens) for development")]
struct Args {
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    agents: u32,
    /// Extra names or addresses of the core, comma-separated.
    #[arg(long, value_delimiter = ',')]
    san: Vec<String>,
}

fn main() -> std::process::ExitCode {
    let a = Args::parse();
    let sans: Vec<&str> = a.san.iter().map(String::as_str).collect();
    match kit::Kit::generate(&a.out, a.agents, &sans) {
        Ok(k) => {
            println!("{}", k.dir.display());
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("devcert: {}: {e}", a.out.display());
            std::process::ExitCode::FAILURE
        }
    }
}
