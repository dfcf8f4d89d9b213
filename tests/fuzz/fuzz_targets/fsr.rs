//! Serial bytes through the FSR line decoder, fed in pieces whose sizes the first byte sets,
//! and each line of the input through `parse_line` directly.
#![no_main]

use libfuzzer_sys::fuzz_target;
use segflow_nodes::protocol::fsr::{LineDecoder, parse_line};

fuzz_target!(|data: &[u8]| {
    let Some((&piece, bytes)) = data.split_first() else {
        return;
    };
    let mut decoder = LineDecoder::default();
    for chunk in bytes.chunks(usize::from(piece).max(1)) {
        decoder.feed(chunk, &mut |_| {});
    }
    for line in String::from_utf8_lossy(bytes).split('\n') {
        let _ = parse_line(line);
    }
});
