//! `servod-exporter`: see the library's documentation.

fn main() -> std::process::ExitCode {
    servod_exporter::main()
}
