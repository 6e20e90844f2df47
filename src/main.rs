//! The `threadgauge` command line.

fn main() -> std::process::ExitCode {
    threadgauge::cli::main()
}
