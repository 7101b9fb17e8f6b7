//! Tampering: a changed state is reported at its tick, particle and field; a changed command
//! at the first state after it.

use crate::session::recorded;
use crate::PUSH_Y;
use particled::daemon::record::{read_bytes, Entry, RecordedCommand};
use particled::protocol::ForceCmd;
use particled::replay::{replay_bytes, Field, Mismatch, ReplayOptions};

/// The bytes of a MessagePack float64.
fn msgpack_f64(x: f64) -> [u8; 9] {
    let mut b = [0xcb; 9];
    b[1..].copy_from_slice(&x.to_be_bytes());
    b
}

fn find_all(haystack: &[u8], needle: &[u8]) -> Vec<usize> {
    haystack
        .windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect()
}

#[test]
fn a_tampered_state_is_reported_at_its_tick_particle_and_field() {
    let (path, _) = recorded("tamper-state.mcap");
    let bytes = std::fs::read(&path).expect("file");
    let recording = read_bytes(&bytes).expect("reads");
    let states: Vec<_> = recording
        .entries
        .iter()
        .filter_map(|e| match e {
            Entry::State(s) => Some(s),
            _ => None,
        })
        .collect();
    // A velocity component of the 8th state whose encoding occurs once in the file.
    let index = 7;
    let state = states[index];
    let (particle, axis, bytes_at) = (1..state.v.len())
        .flat_map(|p| (0..3).map(move |a| (p, a)))
        .find_map(|(p, a)| {
            let at = find_all(&bytes, &msgpack_f64(state.v[p][a]));
            (at.len() == 1).then(|| (p, a, at[0]))
        })
        .expect("a unique velocity component");
    let mut tampered = bytes.clone();
    tampered[bytes_at + 8] ^= 1;

    let report = replay_bytes(&tampered, ReplayOptions::default()).expect("replays");
    let expected = state.v[particle][axis];
    match report.mismatch {
        Some(Mismatch::Value {
            tick,
            field: Field::V,
            particle: p,
            axis: a,
            recorded,
            replayed,
        }) => {
            assert_eq!((tick, p, a), (state.tick, particle, axis));
            assert_eq!(replayed.to_bits(), expected.to_bits());
            assert_eq!(recorded.to_bits(), expected.to_bits() ^ 1);
        }
        other => panic!("expected a velocity mismatch, got {other:?}"),
    }
    assert_eq!(report.states_matched, index as u64);
}

#[test]
fn a_changed_command_is_reported_at_the_first_state_after_it() {
    let (path, _) = recorded("tamper-command.mcap");
    let bytes = std::fs::read(&path).expect("file");
    let at = find_all(&bytes, &msgpack_f64(PUSH_Y));
    assert_eq!(at.len(), 1, "the pushing force is in the file once");
    let mut tampered = bytes.clone();
    tampered[at[0] + 1..at[0] + 9].copy_from_slice(&(PUSH_Y * 1.001).to_be_bytes());

    let recording = read_bytes(&bytes).expect("reads");
    let command_index = recording
        .entries
        .iter()
        .position(|e| matches!(e, Entry::Command(c) if matches!(c.command, RecordedCommand::Force(ForceCmd::Set { .. }))))
        .expect("the push");
    let Entry::Command(push) = &recording.entries[command_index] else {
        unreachable!()
    };
    let states_before = recording.entries[..command_index]
        .iter()
        .filter(|e| matches!(e, Entry::State(_)))
        .count() as u64;
    let first_after = recording.entries[command_index..]
        .iter()
        .find_map(|e| match e {
            Entry::State(s) => Some(s.tick),
            _ => None,
        })
        .expect("a state after the push");
    assert!(first_after > push.tick);

    let report = replay_bytes(&tampered, ReplayOptions::default()).expect("replays");
    let mismatch = report.mismatch.clone().expect("a mismatch");
    assert_eq!(mismatch.tick(), first_after, "{mismatch}");
    assert_eq!(report.states_matched, states_before, "{report}");
    assert!(report.to_string().contains("MISMATCH"), "{report}");
}
