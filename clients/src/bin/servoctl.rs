//! The `servoctl` binary: see [`servod_clients::servoctl`].

fn main() -> std::process::ExitCode {
    servod_clients::servoctl::main()
}
