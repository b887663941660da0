//! The `pgrl` binary: parse, dispatch, and turn every error into one line and an exit code
//! (2 for usage errors, from clap; 1 otherwise).

use clap::Parser;
use pgrl::cli::{Cli, run};

/// Burn's per-operation overhead is mostly allocation on networks this small.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    // A bug must still end in one readable line, not a backtrace.
    std::panic::set_hook(Box::new(|info| {
        eprintln!("pgrl: internal error: {info}");
    }));
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
