//! servo-demo: see [`servod_cell::demo`]. This executable also plays the cell's roles
//! (`--role servod|mock-robot|mock-tracker …`); servod's role is servod's own command line.

/// servod's allocator, for when this executable runs the `servod` role (it counts the loop
/// thread's allocations that the summary reports).
#[global_allocator]
static ALLOCATOR: servod::alloc::ServodAllocator = servod::alloc::ServodAllocator;

fn main() -> std::process::ExitCode {
    servod_cell::roles::dispatch(servod::cli::main).unwrap_or_else(servod_cell::demo::main)
}
