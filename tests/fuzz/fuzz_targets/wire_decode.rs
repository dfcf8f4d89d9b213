//! Wire payloads through the one-shot decoder and twice through one caching `Decoder` (the
//! second time the channel list comes from its cache). A payload that decodes must encode back
//! to the same bytes, whichever way it was decoded.
#![no_main]

use libfuzzer_sys::fuzz_target;
use segflow::wire;

fuzz_target!(|data: &[u8]| {
    let once = wire::decode(data);
    let mut decoder = wire::Decoder::new();
    for _ in 0..2 {
        let cached = decoder.decode(data);
        assert_eq!(
            cached.is_ok(),
            once.is_ok(),
            "the cache changes what decodes"
        );
        if let Ok(msg) = cached {
            let again = wire::encode(&msg).expect("a decoded message encodes");
            assert_eq!(again, data, "decode then encode gives the payload back");
        }
    }
});
