//! Serial bytes through the CyberGlove record decoder: the first byte sets the number of
//! sensors (0 to 31), the second the header (`S` or `G`) and the size of the pieces fed; the
//! reply scanners read the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use segflow_nodes::protocol::cyberglove::{
    POLL, RecordDecoder, STREAM, fraction, query_reply, setter_echo,
};

fuzz_target!(|data: &[u8]| {
    let [sensors, mode, bytes @ ..] = data else {
        return;
    };
    let sensors = usize::from(sensors % 32);
    let header = if mode & 1 == 0 { STREAM } else { POLL };
    let piece = usize::from(mode >> 1).max(1);
    let mut decoder = RecordDecoder::new(sensors, header);
    for chunk in bytes.chunks(piece) {
        decoder.feed(chunk, &mut |record| {
            assert_eq!(record.len(), sensors, "a record has one byte per sensor");
            record
                .iter()
                .for_each(|&b| assert!((0.0..=1.0).contains(&fraction(b))));
        });
    }
    let _ = query_reply(bytes, b'S');
    let _ = setter_echo(bytes, b'U');
});
