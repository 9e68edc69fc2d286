fn main() -> std::process::ExitCode {
    mmvi::cli::main()
}
