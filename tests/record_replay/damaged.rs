//! Damaged files: one cut anywhere reads every complete record before the cut and replays
//! up to it; one that lost records is refused (lost states only when allowed).

use crate::session::recorded;
use crate::temp;
use particled::daemon::record::{read_bytes, Entry, ReadError};
use particled::replay::{replay, replay_bytes, replay_with, ReplayError, ReplayOptions};

/// Where each MCAP record ends, and where each message record on a channel replay reads
/// ends, walking the records as the specification lays them out (8 magic bytes, then opcode
/// u8, length u64 LE, body); the Foxglove channels (topics starting with `/`) are left out
/// of the second.
fn record_ends(bytes: &[u8]) -> (Vec<usize>, Vec<usize>) {
    let (mut records, mut messages) = (vec![8], Vec::new());
    let mut foxglove = Vec::new();
    let mut i = 8;
    while i + 9 <= bytes.len() {
        let op = bytes[i];
        let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap()) as usize;
        let body = &bytes[i + 9..i + 9 + len];
        let end = i + 9 + len;
        let u16_at = |k: usize| u16::from_le_bytes([body[k], body[k + 1]]);
        if op == 0x04 {
            // A channel: id u16, schema id u16, topic as u32 LE length and bytes.
            let n = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
            if body[8..8 + n].starts_with(b"/") {
                foxglove.push(u16_at(0));
            }
        }
        if op == 0x05 && !foxglove.contains(&u16_at(0)) {
            messages.push(end);
        }
        records.push(end);
        if op == 0x02 {
            break; // the footer
        }
        i = end;
    }
    (records, messages)
}

#[test]
fn a_file_cut_anywhere_reads_every_complete_record_before_the_cut() {
    let (path, stats) = recorded("cut.mcap");
    let bytes = std::fs::read(&path).expect("file");
    let full = read_bytes(&bytes).expect("reads");
    let (records, ends) = record_ends(&bytes);
    // scene, the entries, end.
    assert_eq!(ends.len(), full.entries.len() + 2);
    let mut replayed = 0;
    // Some 200 replays, at cuts spread over the file.
    let stride = (bytes.len() / 200) | 1;
    // Every cut within 16 bytes of a record boundary (the opcode, the length, the start of
    // the body), and one in 31 of those inside a record, which differ only in where the
    // body is cut: the Foxglove schemas and frames make the file long.
    let near = |cut: usize| records.iter().any(|&r| cut.abs_diff(r) <= 16);
    for cut in (0..=bytes.len()).filter(|&c| near(c) || c % 31 == 0 || c % stride == 0) {
        let part = &bytes[..cut];
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        if complete == 0 {
            assert!(
                matches!(read_bytes(part), Err(ReadError::NoScene(_))),
                "cut at {cut}"
            );
            continue;
        }
        let recording = read_bytes(part).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let n = (complete - 1).min(full.entries.len());
        assert_eq!(recording.entries.len(), n, "cut at {cut}");
        assert!(recording.entries[..] == full.entries[..n], "cut at {cut}");
        let has_end = complete == ends.len();
        assert_eq!(recording.end.is_some(), has_end, "cut at {cut}");
        assert_eq!(recording.stopped_early.is_some(), !has_end, "cut at {cut}");
        if cut % stride == 0 || cut == bytes.len() {
            let report = replay_bytes(part, ReplayOptions::default())
                .unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
            assert!(report.matched(), "cut at {cut}: {report}");
            let states = recording
                .entries
                .iter()
                .filter(|e| matches!(e, Entry::State(_)))
                .count() as u64;
            assert_eq!(report.states_matched, states, "cut at {cut}");
            assert_eq!(report.complete, has_end);
            replayed += 1;
        }
    }
    assert!(replayed > 10);
    // The same on disk, through the path API, cut two thirds of the way through the records.
    let cut_path = temp("cut-on-disk.mcap");
    let (first, last) = (ends[0], ends[ends.len() - 1]);
    std::fs::write(&cut_path, &bytes[..first + (last - first) * 2 / 3]).expect("write");
    let report = replay(&cut_path).expect("replays");
    assert!(report.matched() && !report.complete && report.stopped_early.is_some());
    assert!(report.states_matched > 0 && report.states_matched < stats.counts.states);
    assert!(report.to_string().contains("ends early"), "{report}");
}

/// Removes the `n`-th message record on `topic` (counted from 0) from the file.
fn without_message(bytes: &[u8], topic_channel: u16, n: usize) -> Vec<u8> {
    let mut i = 8;
    let mut seen = 0;
    while i + 9 <= bytes.len() {
        let op = bytes[i];
        let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap()) as usize;
        let end = i + 9 + len;
        if op == 0x05 {
            let channel = u16::from_le_bytes([bytes[i + 9], bytes[i + 10]]);
            if channel == topic_channel {
                if seen == n {
                    let mut out = bytes[..i].to_vec();
                    out.extend_from_slice(&bytes[end..]);
                    return out;
                }
                seen += 1;
            }
        }
        i = end;
    }
    panic!("no such message");
}

/// The channel id of `topic`, from the channel records.
fn channel_id(bytes: &[u8], topic: &str) -> u16 {
    let mut i = 8;
    while i + 9 <= bytes.len() {
        let op = bytes[i];
        let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap()) as usize;
        if op == 0x04 {
            // id u16, schema id u16, topic: u32 length + bytes
            let body = &bytes[i + 9..];
            let id = u16::from_le_bytes([body[0], body[1]]);
            let tlen = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
            if &body[8..8 + tlen] == topic.as_bytes() {
                return id;
            }
        }
        i += 9 + len;
    }
    panic!("no channel {topic}");
}

#[test]
fn a_recording_that_lost_records_is_refused() {
    let (path, stats) = recorded("lossy.mcap");
    let bytes = std::fs::read(&path).expect("file");

    let no_command = without_message(&bytes, channel_id(&bytes, "command"), 3);
    let err = replay_bytes(&no_command, ReplayOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            ReplayError::Lossy {
                commands: 1,
                step_failures: 0,
                states: 0
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("dropped 1 commands"), "{err}");
    // Not even with lost states allowed.
    let lenient = ReplayOptions {
        allow_lost_states: true,
    };
    assert!(matches!(
        replay_bytes(&no_command, lenient),
        Err(ReplayError::Lossy { commands: 1, .. })
    ));

    let no_failure = without_message(&bytes, channel_id(&bytes, "step_failure"), 0);
    assert!(matches!(
        replay_bytes(&no_failure, lenient),
        Err(ReplayError::Lossy {
            step_failures: 1,
            ..
        })
    ));

    let no_state = without_message(&bytes, channel_id(&bytes, "state"), 4);
    assert!(matches!(
        replay_bytes(&no_state, ReplayOptions::default()),
        Err(ReplayError::Lossy {
            commands: 0,
            step_failures: 0,
            states: 1
        })
    ));
    let report = replay_bytes(&no_state, lenient).expect("replays with lost states allowed");
    assert!(report.matched(), "{report}");
    assert_eq!(report.lost_states, 1);
    assert_eq!(report.states_matched, stats.counts.states - 1);

    // The untouched file is fine, through every entry point.
    assert!(replay_with(&path, lenient).expect("replays").matched());
}
