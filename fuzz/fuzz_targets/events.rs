//! Any bytes, read as what a node may receive — 56-byte shared-memory events, 64-byte journal
//! records, and CDR samples of /gbar/events — must never panic the decoders or the estimator,
//! and nothing invalid may be folded in.
#![no_main]

use std::sync::OnceLock;

use gbar::config::Config;
use gbar::live::estimator::{LiveEstimator, Received};
use gbar::live::journal;
use libfuzzer_sys::fuzz_target;
use rustdds::no_key::DeserializerAdapter;

fn config() -> &'static Config {
    static C: OnceLock<Config> = OnceLock::new();
    C.get_or_init(|| {
        Config::from_toml_str(
            include_str!("../../launch_configs/paper-walls.toml"),
            gbar::config::Origin::Inline,
        )
        .unwrap()
    })
}

fuzz_target!(|data: &[u8]| {
    let mut live = LiveEstimator::new(config(), None);
    for chunk in data.chunks_exact(journal::PAYLOAD_BYTES) {
        let m = journal::decode_payload(chunk.try_into().unwrap());
        let r = live.on_event(&m).unwrap();
        if matches!(r, Received::Accepted(_)) {
            let e = m.to_event().expect("accepted events have a known surface");
            assert!(live.accumulator().validate(&e).is_ok(), "invalid event folded in: {m:?}");
        }
    }
    for chunk in data.chunks(journal::RECORD_BYTES) {
        let _ = journal::decode(chunk);
    }
    let _ = rustdds::CDRDeserializerAdapter::<gbar::msg::AnnihilationEvent>::from_bytes(
        data,
        rustdds::RepresentationIdentifier::CDR_LE,
    );
});
