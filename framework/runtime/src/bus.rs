//! The [`Bus`] of the nodes a runtime runs: its Zenoh session, for nodes that bridge to other
//! systems on keys that are not the graph's.

use zenoh::Wait;

use segflow::bus::{Bus, Deliver, RawPublisher, RawSample};

/// A runtime's session, lent to bridging nodes.
pub(crate) struct ZenohBus {
    pub session: zenoh::Session,
}

struct Publisher(zenoh::pubsub::Publisher<'static>);

impl RawPublisher for Publisher {
    fn put(&mut self, payload: Vec<u8>, attachment: Option<Vec<u8>>) -> Result<(), String> {
        self.0
            .put(payload)
            .attachment(attachment)
            .wait()
            .map_err(|e| format!("Zenoh put on {}: {e}", self.0.key_expr()))
    }

    fn has_subscribers(&self) -> bool {
        self.0.matching_status().wait().is_ok_and(|s| s.matching())
    }
}

impl Bus for ZenohBus {
    fn subscribe(&self, key: &str, deliver: Deliver) -> Result<Box<dyn Send>, String> {
        let subscriber = self
            .session
            .declare_subscriber(key.to_owned())
            .callback(move |sample: zenoh::sample::Sample| {
                deliver(RawSample {
                    key: sample.key_expr().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
                })
            })
            .wait()
            .map_err(|e| format!("cannot subscribe to {key}: {e}"))?;
        Ok(Box::new(subscriber))
    }

    fn publisher(&self, key: &str) -> Result<Box<dyn RawPublisher>, String> {
        let publisher = self
            .session
            .declare_publisher(key.to_owned())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| format!("cannot publish on {key}: {e}"))?;
        Ok(Box::new(Publisher(publisher)))
    }

    fn declare_token(&self, key: &str) -> Result<Box<dyn Send>, String> {
        let token = self
            .session
            .liveliness()
            .declare_token(key.to_owned())
            .wait()
            .map_err(|e| format!("cannot declare the liveliness token {key}: {e}"))?;
        Ok(Box::new(token))
    }

    fn session_id(&self) -> String {
        self.session.zid().to_string()
    }
}
