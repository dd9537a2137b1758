//! The `mock-robot` binary: see [`servod_mocks::mock_robot`].

fn main() -> std::process::ExitCode {
    servod_mocks::mock_robot::main(std::env::args_os().collect())
}
