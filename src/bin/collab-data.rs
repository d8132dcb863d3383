//! `collab-data`: dataset inspection and ingest. All logic lives in `collab::cli`.

fn main() -> std::process::ExitCode {
    collab::cli::main()
}
