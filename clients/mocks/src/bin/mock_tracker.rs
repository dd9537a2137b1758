//! The `mock-tracker` binary: see [`servod_mocks::mock_tracker`].

fn main() -> std::process::ExitCode {
    servod_mocks::mock_tracker::main(std::env::args_os().collect())
}
