fn main() -> std::process::ExitCode {
    fusionseg::cli::main()
}
