//! The `hemotwin` command line: serve, work the queue, simulate, fit, profile, sample,
//! study and benchmark (`src/cli/`, `docs/cli.md`).

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
