//! A stream CSV (`StreamCsv`, which reads a path) written to a temporary file per input, then
//! read in small batches so that the batch boundaries fall inside the file.
#![no_main]

use std::io::Write;

use libfuzzer_sys::fuzz_target;
use segflow_nodes::dataset::StreamCsv;

fuzz_target!(|data: &[u8]| {
    let mut file = tempfile::Builder::new()
        .suffix(".csv")
        .tempfile()
        .expect("a temporary file");
    file.write_all(data).expect("written");
    let Ok(mut csv) = StreamCsv::open(file.path()) else {
        return;
    };
    let width = csv.channels().len();
    let (mut timestamps_ns, mut values) = (Vec::new(), Vec::new());
    while let Ok(rows) = csv.read(3, &mut timestamps_ns, &mut values) {
        assert_eq!(values.len(), timestamps_ns.len() * width, "whole rows only");
        if rows == 0 {
            break;
        }
    }
    assert_eq!(values.len(), timestamps_ns.len() * width, "whole rows only");
});
