//! NatNet datagrams to poses as `driver.natnet` makes them: the first byte picks the protocol
//! layout (3.0, 3.1, 4.0, 4.1) and whether the frame follows a reconnection; the rest is split
//! into datagrams at each `|` byte pair so that the frame clock sees several frames.
#![no_main]

use libfuzzer_sys::fuzz_target;
use natnet::{Decoder, Version};
use segflow_nodes::protocol::natnet::{FrameClock, poses};

const VERSIONS: [Version; 4] = [
    Version::new(3, 0, 0, 0),
    Version::new(3, 1, 0, 0),
    Version::new(4, 0, 0, 0),
    Version::new(4, 1, 0, 0),
];

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let decoder = Decoder::new(VERSIONS[usize::from(mode % 4)]).expect("a supported version");
    let bodies = [1, 2, -1];
    let mut clock = FrameClock::default();
    let mut last = None;
    let mut fresh = mode & 4 != 0;
    for datagram in split(rest) {
        if let Ok(Some(p)) = poses(decoder, datagram, &bodies) {
            assert_eq!(p.values.len(), 6 * bodies.len(), "six values per body");
            if let Some(t) = clock.stamp(p.t_ns, std::mem::take(&mut fresh)) {
                assert!(last.is_none_or(|last| t > last), "stamps increase");
                last = Some(t);
            }
            fresh = mode & 8 != 0;
        }
    }
});

/// The datagrams of one input, separated by `||`.
fn split(bytes: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut rest = Some(bytes);
    std::iter::from_fn(move || {
        let bytes = rest?;
        match bytes.windows(2).position(|w| w == b"||") {
            Some(k) => {
                rest = Some(&bytes[k + 2..]);
                Some(&bytes[..k])
            }
            None => {
                rest = None;
                Some(bytes)
            }
        }
    })
}
