//! The node contract: construction from parameters, then `process` (or `produce` for a
//! source). Every other hook has a default.

use crate::message::{Body, Message, MessageKind, Samples};
use crate::registry::DeclaredOutput;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Errors a node returns while running; the runtime adds the node id and kind.
pub type NodeError = anyhow::Error;

/// What a source's `produce` says about the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// More may come; call `produce` again.
    Continue,
    /// The source is exhausted; the runtime sends end-of-stream on every output.
    Finished,
}

/// A processing step. Sources implement [`Node::produce`], all others [`Node::process`].
///
/// Construction must be cheap and free of side effects (`segflow check` builds every node to
/// validate it); open files and devices in [`Node::start`]. A node runs on its own thread, so
/// blocking reads and long computations are fine; a source's `produce` should still return
/// within about 100 ms so that Ctrl-C is honoured promptly.
pub trait Node: Send {
    /// Called once before the first message.
    fn start(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        Ok(())
    }

    /// Sources only: emit what is available and say whether more will come.
    fn produce(&mut self, _out: &mut Outputs) -> Result<Flow, NodeError> {
        Ok(Flow::Finished)
    }

    /// A message arrived on input port number `input` (in declaration order; for a port that
    /// takes several wirings, each wiring is its own number, see [`crate::registry::InputPort`]).
    /// End-of-stream is not passed here: the runtime calls [`Node::finish`] once every input
    /// has ended.
    fn process(
        &mut self,
        _input: usize,
        _msg: Message,
        _out: &mut Outputs,
    ) -> Result<(), NodeError> {
        Ok(())
    }

    /// Every input has ended, or the run is stopping: emit what is pending and flush.
    fn finish(&mut self, _out: &mut Outputs) -> Result<(), NodeError> {
        Ok(())
    }

    /// Called instead of [`Node::finish`] when another node failed: a node that replaces an
    /// earlier result (a sink's file) keeps what it has aside instead. By default the same
    /// as `finish`, so the rest of the graph still drains.
    fn abandon(&mut self, out: &mut Outputs) -> Result<(), NodeError> {
        self.finish(out)
    }

    /// One line for the end-of-run summary, e.g. where a sink wrote its output.
    fn summary(&self) -> Option<String> {
        None
    }

    /// Sources only: how much of a finite input has been sent, from 0 to 1, for the progress
    /// bar of a long offline run; `None` when unknown or endless (a device).
    fn progress(&self) -> Option<f64> {
        None
    }
}

fn declared(ports: &[crate::registry::OutputPort]) -> Vec<DeclaredOutput> {
    ports
        .iter()
        .map(|p| DeclaredOutput {
            port: p.name.to_owned(),
            kind: p.kind,
        })
        .collect()
}

/// Where an output port's messages go (the runtime's edges).
pub trait Publish: Send {
    /// Delivers one message, its sequence number stamped.
    fn publish(&mut self, msg: Message) -> Result<(), NodeError>;
}

enum Destination {
    Collect(Vec<Message>),
    Publish(Box<dyn Publish>),
}

struct OutPort {
    name: String,
    kind: MessageKind,
    seq: u64,
    destination: Destination,
}

/// A node's output ports. The runtime publishes each message as it is sent; tests and
/// benchmarks use [`Outputs::collecting`] and read what was sent with [`Outputs::take`].
pub struct Outputs {
    ports: Vec<OutPort>,
    error: Option<NodeError>,
}

impl Outputs {
    /// Outputs that keep every message in memory, for calling a node directly.
    pub fn collecting(ports: &[crate::registry::OutputPort]) -> Self {
        Self::collecting_declared(&declared(ports))
    }

    /// The same for ports named by a node's parameters ([`crate::registry::KindInfo::outputs_for`]).
    pub fn collecting_declared(ports: &[DeclaredOutput]) -> Self {
        Outputs {
            ports: ports
                .iter()
                .map(|p| OutPort {
                    name: p.port.clone(),
                    kind: p.kind,
                    seq: 0,
                    destination: Destination::Collect(Vec::new()),
                })
                .collect(),
            error: None,
        }
    }

    /// Outputs that hand every message to a publisher (the runtime's edges), one per port in
    /// port order.
    pub fn publishing(ports: &[DeclaredOutput], publishers: Vec<Box<dyn Publish>>) -> Self {
        Outputs {
            ports: ports
                .iter()
                .zip(publishers)
                .map(|(p, publisher)| OutPort {
                    name: p.port.clone(),
                    kind: p.kind,
                    seq: 0,
                    destination: Destination::Publish(publisher),
                })
                .collect(),
            error: None,
        }
    }

    /// Sends a message on output port number `port`. The sequence number is stamped here.
    /// A failure (wrong message kind for the port, a transport error) is kept and ends the
    /// node after the current call returns.
    pub fn send(&mut self, port: usize, mut msg: Message) {
        if self.error.is_some() {
            return;
        }
        let Some(out) = self.ports.get_mut(port) else {
            self.error = Some(anyhow::anyhow!(
                "sent on output port number {port}, but the node declares {} outputs",
                self.ports.len()
            ));
            return;
        };
        if let Some(kind) = msg.kind()
            && kind != out.kind
        {
            self.error = Some(anyhow::anyhow!(
                "sent {kind} on output `{}`, which is declared to carry {}",
                out.name,
                out.kind
            ));
            return;
        }
        msg.seq = out.seq;
        out.seq += 1;
        match &mut out.destination {
            Destination::Collect(v) => v.push(msg),
            Destination::Publish(p) => {
                if let Err(e) = p.publish(msg) {
                    self.error = Some(e.context(format!("sending on output `{}`", out.name)));
                }
            }
        }
    }

    /// Sends a sample batch on `port`.
    pub fn send_samples(&mut self, port: usize, stream: &str, samples: Samples) {
        self.send(port, Message::new(stream, Body::Samples(samples)));
    }

    /// Sends end-of-stream on every port.
    pub fn end_all(&mut self) {
        for port in 0..self.ports.len() {
            self.send(port, Message::new("", Body::EndOfStream));
        }
    }

    /// The messages collected on `port` so far (empty for publishing outputs).
    pub fn take(&mut self, port: usize) -> Vec<Message> {
        match self.ports.get_mut(port).map(|p| &mut p.destination) {
            Some(Destination::Collect(v)) => std::mem::take(v),
            _ => Vec::new(),
        }
    }

    /// The first send error since the last call, if any.
    pub fn take_error(&mut self) -> Option<NodeError> {
        self.error.take()
    }
}

/// Asks the sources to stop; the rest of the graph then drains and flushes. Raised by a
/// failing node, it also says the run failed, so that sinks keep what they wrote aside instead
/// of replacing earlier results with a partial one ([`Node::abandon`]).
#[derive(Debug, Clone, Default)]
pub struct StopSignal(Arc<StopState>);

#[derive(Debug, Default)]
struct StopState {
    requested: AtomicBool,
    failed: AtomicBool,
}

impl StopSignal {
    /// A signal not yet raised.
    pub fn new() -> Self {
        Self::default()
    }
    /// Raises it.
    pub fn request(&self) {
        self.0.requested.store(true, Ordering::SeqCst);
    }
    /// Whether it was raised.
    pub fn is_requested(&self) -> bool {
        self.0.requested.load(Ordering::SeqCst)
    }
    /// Raises it because a node failed.
    pub fn fail(&self) {
        self.0.failed.store(true, Ordering::SeqCst);
        self.request();
    }
    /// Whether a node failed.
    pub fn has_failed(&self) -> bool {
        self.0.failed.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::OutputPort;

    const PORTS: &[OutputPort] = &[OutputPort {
        name: "out",
        kind: MessageKind::ChangePoints,
        doc: "",
    }];

    #[test]
    fn send_stamps_sequence_numbers_and_checks_kind() {
        let mut out = Outputs::collecting(PORTS);
        let cp = Body::ChangePoint(crate::message::ChangePoint {
            t_ns: 0,
            index: 0,
            score: 0.0,
            probability: f64::NAN,
        });
        out.send(0, Message::new("s", cp.clone()));
        out.send(0, Message::new("s", cp));
        let sent = out.take(0);
        assert_eq!(sent.iter().map(|m| m.seq).collect::<Vec<_>>(), vec![0, 1]);
        assert!(out.take_error().is_none());

        out.send(
            0,
            Message::new(
                "s",
                Body::Segment(crate::message::Segment {
                    start_ns: 0,
                    end_ns: 0,
                    start_index: 0,
                    end_index: 0,
                    label: String::new(),
                }),
            ),
        );
        let err = out.take_error().expect("wrong kind must be refused");
        assert_eq!(
            err.to_string(),
            "sent segments on output `out`, which is declared to carry change_points"
        );
        out.send(3, Message::new("s", Body::EndOfStream));
        assert!(out.take_error().is_some());
    }
}
