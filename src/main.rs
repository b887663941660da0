//! The `pgrl` binary: the command line with the built-in environments (`cli::main_with`).

/// Burn's per-operation overhead is mostly allocation on networks this small.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    pgrl::cli::main_with(pgrl::env::Registry::builtin())
}
