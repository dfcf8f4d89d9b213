//! The built-in segflow node kinds. Each kind is one file, a thin adapter from messages to the
//! plain maths in [`maths`].

pub mod changepoint;
pub mod maths;
pub mod replay;
pub mod signal;
pub mod sinks;
pub mod tcpd;

use segflow::Registry;

/// Every built-in kind.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    r.register::<replay::csv::ReplayCsv>()
        .register::<signal::lowpass::LowPassNode>()
        .register::<changepoint::bocpd::BocpdNode>()
        .register::<changepoint::fearnhead::FearnheadNode>()
        .register::<changepoint::zvc::ZvcNode>()
        .register::<sinks::csv::SinkCsv>()
        .register::<sinks::jsonl::SinkJsonl>()
        .register::<sinks::console::SinkConsole>();
    r
}
