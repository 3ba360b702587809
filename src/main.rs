fn main() -> std::process::ExitCode {
    tiepoint::cli::main()
}
