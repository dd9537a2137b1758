//! The `servoctl` binary: see [`servoctl::commands`].

fn main() -> std::process::ExitCode {
    servoctl::commands::main()
}
