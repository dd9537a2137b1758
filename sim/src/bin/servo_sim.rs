//! servo-sim: the paper's experiments offline; see [`servod_sim::cli`].

fn main() -> std::process::ExitCode {
    servod_sim::cli::main()
}
