//! A `segflow` with one more node kind: the same CLI (`run`, `check`, `nodes`, `graph`) over
//! the built-in kinds plus `example.scale`.

fn main() -> std::process::ExitCode {
    segflow::cli::main(segflow_examples::registry())
}
