//! The decoder: arbitrary bytes, plausible command maps and mutated valid commands decode as
//! every command type to a message that round-trips, or to a `bad_request`, never a panic;
//! deep nesting and huge lengths are refused.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::commands::{command_map, mutated, KINDS};
use crate::count;
use crate::mp::encode_mp;
use particled::protocol::{self, Code, ControlCmd, ForceCmd, Message, ParamCmd};
use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, TestCaseError, TestRunner};

/// What the decoder made of the payloads of one property.
#[derive(Default)]
struct Decodes {
    decoded: AtomicU64,
    refused: AtomicU64,
}

/// Decodes `bytes` as `T` under `limit`: a message that re-encodes to the bytes it decodes
/// from again, or a `bad_request` with a message; never a panic.
fn decodes_cleanly<T: Message>(
    bytes: &[u8],
    limit: usize,
    tally: &Decodes,
) -> Result<(), TestCaseError> {
    match protocol::decode_bounded::<T>(bytes, limit) {
        Ok(value) => {
            count(&tally.decoded);
            prop_assert!(bytes.len() <= limit, "a payload over the limit decoded");
            let again = protocol::encode(&value);
            let back: T = protocol::decode(&again).map_err(|e| {
                TestCaseError::fail(format!("a decoded {} does not decode again: {e}", T::NAME))
            })?;
            prop_assert_eq!(
                protocol::encode(&back),
                again,
                "{} does not round-trip",
                T::NAME
            );
        }
        Err(e) => {
            count(&tally.refused);
            let e = protocol::Error::from(&e);
            prop_assert_eq!(e.code, Code::BadRequest, "{}", e);
            prop_assert!(!e.message.is_empty());
        }
    }
    Ok(())
}

fn decodes_as_every_command(
    bytes: &[u8],
    limit: usize,
    tally: &Decodes,
) -> Result<(), TestCaseError> {
    decodes_cleanly::<ForceCmd>(bytes, limit, tally)?;
    decodes_cleanly::<ParamCmd>(bytes, limit, tally)?;
    decodes_cleanly::<ControlCmd>(bytes, limit, tally)
}

const LIMIT: usize = 65536;
const DECODER_CASES: u32 = 20_000;

fn run_decoder(name: &str, strategy: BoxedStrategy<(Vec<u8>, usize)>) {
    let tally = Decodes::default();
    let config = ProptestConfig {
        cases: DECODER_CASES,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let mut runner = TestRunner::new(config);
    let result = runner.run(&strategy, |(bytes, limit)| {
        decodes_as_every_command(&bytes, limit, &tally)
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
    eprintln!(
        "{name}: {DECODER_CASES} cases, each decoded as ForceCmd, ParamCmd and ControlCmd: \
         {} decoded, {} refused as bad_request",
        tally.decoded.load(Ordering::Relaxed),
        tally.refused.load(Ordering::Relaxed),
    );
}

#[test]
fn arbitrary_bytes_never_panic_the_decoder() {
    run_decoder(
        "arbitrary bytes",
        (
            prop_oneof![
                4 => proptest::collection::vec(any::<u8>(), 0..256),
                // Behind a map header, so the decoder looks further in.
                2 => (0x80u8..0x90, proptest::collection::vec(any::<u8>(), 0..128))
                    .prop_map(|(h, mut rest)| { rest.insert(0, h); rest }),
                1 => proptest::collection::vec(any::<u8>(), LIMIT - 4..LIMIT + 4),
            ],
            prop_oneof![3 => Just(LIMIT), 1 => 0usize..300],
        )
            .boxed(),
    );
}

#[test]
fn plausible_commands_never_panic_the_decoder() {
    run_decoder(
        "plausible command maps",
        (
            proptest::sample::select(KINDS.to_vec()).prop_flat_map(command_map),
            prop_oneof![3 => Just(LIMIT), 1 => 0usize..300],
        )
            .prop_map(|(m, limit)| (encode_mp(&m), limit))
            .boxed(),
    );
}

#[test]
fn mutated_commands_never_panic_the_decoder() {
    run_decoder(
        "mutated valid commands",
        (
            proptest::sample::select(KINDS.to_vec()).prop_flat_map(mutated),
            Just(LIMIT),
        )
            .boxed(),
    );
}

/// Refused by every command decoder, without a panic or a stack overflow.
fn refused_by_all(bytes: &[u8]) {
    let e = |r: Result<(), protocol::ProtocolError>| r.expect_err("refused");
    e(protocol::decode::<ForceCmd>(bytes).map(drop));
    e(protocol::decode::<ParamCmd>(bytes).map(drop));
    e(protocol::decode::<ControlCmd>(bytes).map(drop));
}

#[test]
fn deep_nesting_and_huge_lengths_are_refused() {
    // {op: [[[...nil]]]} and {op: {k: {k: ... nil}}}, up to 100 000 deep.
    for depth in [1usize, 10, 31, 32, 33, 100, 1000, 100_000] {
        for (open, key) in [(0x91u8, false), (0x81, true)] {
            let mut bytes = vec![0x81, 0xa2, b'o', b'p'];
            for _ in 0..depth {
                bytes.push(open);
                if key {
                    bytes.extend([0xa1, b'k']);
                }
            }
            bytes.push(0xc0);
            refused_by_all(&bytes);
        }
    }
    // Headers that promise more than the payload holds.
    let values = [0xa6, b'v', b'a', b'l', b'u', b'e', b's'];
    for header in [
        vec![0xdf, 0xff, 0xff, 0xff, 0xff],
        vec![0xdd, 0xff, 0xff, 0xff, 0xff],
        vec![0x81, 0xa2, b'o', b'p', 0xdb, 0xff, 0xff, 0xff, 0xff],
        vec![0x81, 0xa2, b'o', b'p', 0xc6, 0xff, 0xff, 0xff, 0xff],
        [
            &[0x82, 0xa2, b'o', b'p', 0xa3, b's', b'e', b't'][..],
            &values,
            &[0xdf, 0xff, 0xff, 0xff, 0xff],
        ]
        .concat(),
    ] {
        refused_by_all(&header);
    }
}
