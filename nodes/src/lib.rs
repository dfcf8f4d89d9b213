//! The built-in segflow node kinds. Each kind is one file, a thin adapter from messages to the
//! plain maths in [`maths`].

pub mod audio;
mod batch;
pub mod changepoint;
pub mod cluster;
pub mod dataset;
mod drivers;
pub mod features;
pub mod mask;
pub mod maths;
mod period;
pub mod plan;
pub mod protocol;
pub mod replay;
pub mod ros2;
pub mod signal;
pub mod sim;
pub mod sinks;
pub mod stream;

use segflow::Registry;

/// Every built-in kind.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    r.register::<drivers::leptrino::LeptrinoNode>()
        .register::<drivers::cyberglove::CyberGloveNode>()
        .register::<drivers::fsr::FsrNode>()
        .register::<drivers::natnet::NatNetNode>()
        .register::<drivers::audio::AudioNode>()
        .register::<replay::csv::ReplayCsvNode>()
        .register::<replay::wav::ReplayWavNode>()
        .register::<replay::trial::ReplayTrialNode>()
        .register::<replay::dataset::ReplayDatasetNode>()
        .register::<replay::mcap::ReplayMcapNode>()
        .register::<sim::peg_in_hole::PegInHoleNode>()
        .register::<sim::bottle_lid::BottleLidNode>()
        .register::<sim::bimanual_bottle::BimanualBottleNode>()
        .register::<signal::lowpass::LowPassNode>()
        .register::<signal::derivative::DerivativeNode>()
        .register::<signal::normalize::NormalizeNode>()
        .register::<audio::normalize::AudioNormalizeNode>()
        .register::<features::dft::DftNode>()
        .register::<stream::select::SelectNode>()
        .register::<stream::merge::MergeNode>()
        .register::<stream::align::AlignNode>()
        .register::<mask::inactive::MaskInactiveNode>()
        .register::<changepoint::bocpd::BocpdNode>()
        .register::<changepoint::fearnhead::FearnheadNode>()
        .register::<changepoint::pelt::PeltNode>()
        .register::<changepoint::zvc::ZvcNode>()
        .register::<cluster::dbscan::DbscanNode>()
        .register::<cluster::omm::OmmNode>()
        .register::<plan::scurve::ScurveNode>()
        .register::<ros2::subscribe::Ros2SubscribeNode>()
        .register::<ros2::publish::Ros2PublishNode>()
        .register::<sinks::csv::SinkCsvNode>()
        .register::<sinks::jsonl::SinkJsonlNode>()
        .register::<sinks::mcap::SinkMcapNode>()
        .register::<sinks::foxglove::SinkFoxgloveNode>()
        .register::<sinks::wav::SinkWavNode>()
        .register::<sinks::console::SinkConsoleNode>();
    r
}
