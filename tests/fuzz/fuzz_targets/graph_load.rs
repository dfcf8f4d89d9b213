//! Graph text through the loader to a checked graph with every built-in node kind; a refused
//! graph's error is rendered too, since the caret rendering walks the spans the loader made.
#![no_main]

use libfuzzer_sys::fuzz_target;

thread_local! {
    static REGISTRY: segflow::Registry = segflow_nodes::registry();
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    REGISTRY.with(|registry| {
        if let Err(e) = segflow::graph::load_str("fuzz.toml", text, &[], registry) {
            let _ = e.to_string();
        }
    });
});
