//! The `mock-tracker` binary: see [`servod_clients::roles::mock_tracker`].

fn main() -> std::process::ExitCode {
    servod_clients::roles::mock_tracker::main(std::env::args_os().collect())
}
