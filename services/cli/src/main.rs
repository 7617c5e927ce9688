//! `hwlv`: the command-line entry point. See `hwlv --help`.

fn main() -> std::process::ExitCode {
    hwlv_cli::cli::main()
}
