//! The `mock-robot` binary: see [`servod_clients::roles::mock_robot`].

fn main() -> std::process::ExitCode {
    servod_clients::roles::mock_robot::main(std::env::args_os().collect())
}
