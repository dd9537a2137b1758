//! The `servod` binary: the global allocator and the command line of [`servod::cli`].

use std::process::ExitCode;

/// Accounts for (and pools) the real-time thread's allocations; see `servod::alloc`.
#[global_allocator]
static ALLOCATOR: servod::alloc::ServodAllocator = servod::alloc::ServodAllocator;

fn main() -> ExitCode {
    servod::cli::main(std::env::args_os())
}
