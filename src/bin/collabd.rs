//! `collabd`: the flywheel service. All logic lives in `collab::service`.

fn main() -> std::process::ExitCode {
    collab::service::main()
}
