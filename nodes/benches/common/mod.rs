//! What the benchmarks share.

use segflow::{BuildContext, MessageKind, Node, Outputs};

/// xorshift64* uniform numbers, for signals that need no data files.
pub struct Rng(pub u64);

impl Rng {
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    #[allow(dead_code, reason = "not every benchmark draws normal numbers")]
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// "N cores, <CPU model>", for the line every benchmark prints first.
#[allow(dead_code, reason = "not every benchmark prints the machine")]
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_default();
    format!(
        "{} cores, {cpu}",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    )
}

/// A node of the registry, built as the runtime builds it, with outputs that collect.
#[allow(dead_code, reason = "not every benchmark runs nodes")]
pub fn node(kind: &str, params: &str) -> (Box<dyn Node>, Outputs) {
    let registry = segflow_nodes::registry();
    let info = registry.get(kind).expect("a built-in kind");
    let ctx = BuildContext {
        node_id: kind.into(),
        graph: "bench".into(),
        inputs: vec![MessageKind::Samples],
        sources: Vec::new(),
        bus: None,
    };
    let mut node = info
        .build(toml::from_str(params).expect("TOML"), &ctx)
        .unwrap_or_else(|e| panic!("{kind}: {}", e.message));
    let mut out = Outputs::collecting(info.outputs);
    node.start(&mut out).expect("starts");
    (node, out)
}
