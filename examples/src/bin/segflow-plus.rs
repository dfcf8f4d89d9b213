//! A `segflow` with one more node kind: the same command (`run`, `check`, `eval`, `tune`, ...)
//! over the built-in kinds plus `example.scale`.

fn main() -> std::process::ExitCode {
    segflow_cli::main(segflow_examples::registry())
}
