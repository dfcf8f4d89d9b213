//! Serial bytes through the Leptrino framer, fed in pieces whose sizes the first byte sets;
//! every body it gives is parsed as a measurement and as rated limits, as the driver does.
//! The raw input is parsed as a body too, since the parsers are public on their own.
#![no_main]

use libfuzzer_sys::fuzz_target;
use segflow_nodes::protocol::leptrino::{Decoder, Measurement, parse_limits};

fn parse(body: &[u8]) {
    if let Ok(m) = Measurement::parse(body) {
        let _ = m.values(&[1.0; 6]);
    }
    if let Ok(limits) = parse_limits(body) {
        let _ = Measurement {
            counts: [i16::MAX; 6],
            status: Default::default(),
        }
        .values(&limits);
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&piece, bytes)) = data.split_first() else {
        return;
    };
    parse(bytes);
    let mut decoder = Decoder::default();
    for chunk in bytes.chunks(usize::from(piece).max(1)) {
        decoder.feed(chunk, &mut |body| parse(body));
    }
});
