//! The `fusionseg` binary. The command line lives here, apart from the library, so that a
//! program embedding `fusionseg` does not carry clap's argument structs in its API.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
