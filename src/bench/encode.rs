//! `particled bench --encode`: what the two state encodings cost the state publisher. Bytes per
//! message and encode time per message of the plain State (`P/state`, arrays of `[x, y, z]`)
//! and the packed ones (`P/state/packed`, little-endian `f64` binaries, and
//! `P/state/packed/f32`), with velocities, at 1e3, 1e4 and 1e5 particles, each encoded as
//! the publisher does: into a buffer reused from one message to the next; and bytes a second,
//! at the default state rate and at the most one core encodes.

use super::metrics::{spread, Spread};
use crate::daemon::stepper::Frame;
use crate::protocol::{encode_into, Dtype, Packer};
use anyhow::Result;
use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

/// The particle counts measured.
pub const SIZES: [usize; 3] = [1_000, 10_000, 100_000];

/// Seconds each timed batch of encodes aims at, so the clock's resolution does not matter.
const BATCH_SECONDS: f64 = 0.02;

/// One particle count: the sizes of both messages and their encode times (seconds per
/// message: median, min and max over the repeats).
#[derive(Clone, Debug)]
pub struct Row {
    pub particles: usize,
    pub plain_bytes: usize,
    pub packed_bytes: usize,
    pub f32_bytes: usize,
    pub plain: Spread,
    pub packed: Spread,
    pub f32: Spread,
}

/// A state of `n` particles with full-precision positions and velocities (no short floats
/// the plain encoding could write in fewer bytes; it writes every f64 as 9 bytes anyway).
fn frame(n: usize) -> Frame {
    let mut frame = Frame::new(n);
    frame.tick = 123_456;
    frame.t = 123.456;
    for (i, (x, v)) in frame.x.iter_mut().zip(frame.v.iter_mut()).enumerate() {
        let s = i as f64 * 0.618_033_988_749_895;
        *x = [s.sin(), s.cos() - 1.0, (0.5 * s).sin() * 0.1];
        *v = [s.cos() * 0.3, -s.sin() * 0.3, 1e-3 * s];
    }
    frame
}

/// Times `encode` in batches: one calibrating batch, then `repeats` batches of as many
/// encodes as about [`BATCH_SECONDS`] holds; seconds per encode of each batch.
fn time_per_call(repeats: usize, mut encode: impl FnMut() -> usize) -> Spread {
    let start = Instant::now();
    let mut calls = 0u64;
    while calls < 3 || start.elapsed().as_secs_f64() < BATCH_SECONDS / 4.0 {
        black_box(encode());
        calls += 1;
    }
    let per_call = start.elapsed().as_secs_f64() / calls as f64;
    let batch = ((BATCH_SECONDS / per_call).ceil() as u64).max(3);
    let times: Vec<f64> = (0..repeats)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..batch {
                black_box(encode());
            }
            start.elapsed().as_secs_f64() / batch as f64
        })
        .collect();
    spread(&times)
}

/// Measures every size of `sizes` with `repeats` timed batches per encoding.
pub fn measure(sizes: &[usize], repeats: usize) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for &n in sizes {
        let frame = frame(n);
        let mut buf = Vec::new();
        let mut packer = Packer::default();
        let mut plain = || -> Result<usize> {
            buf.clear();
            encode_into(&frame.view(true), &mut buf)?;
            Ok(buf.len())
        };
        let plain_bytes = plain()?;
        let plain_time = time_per_call(repeats, || plain().unwrap_or(0));
        let mut packed = |dtype| -> Result<usize> {
            Ok(packer
                .encode(dtype, frame.tick, frame.t, &frame.x, Some(&frame.v[..]))?
                .len())
        };
        let packed_bytes = packed(Dtype::F64)?;
        let packed_time = time_per_call(repeats, || packed(Dtype::F64).unwrap_or(0));
        let f32_bytes = packed(Dtype::F32)?;
        let f32_time = time_per_call(repeats, || packed(Dtype::F32).unwrap_or(0));
        rows.push(Row {
            particles: n,
            plain_bytes,
            packed_bytes,
            f32_bytes,
            plain: plain_time,
            packed: packed_time,
            f32: f32_time,
        });
    }
    Ok(rows)
}

/// Microseconds, to three significant figures.
fn us(seconds: f64) -> String {
    let us = seconds * 1e6;
    if us >= 100.0 {
        format!("{us:.0}")
    } else if us >= 10.0 {
        format!("{us:.1}")
    } else {
        format!("{us:.2}")
    }
}

/// The rows as a markdown table: bytes and encode time (median, min..max) per message.
pub fn markdown(rows: &[Row], repeats: usize) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "| particles | plain bytes | packed bytes | f32 bytes | plain encode (us) | packed encode (us) | f32 encode (us) | plain / packed time |"
    );
    let _ = writeln!(out, "|---:|---:|---:|---:|---:|---:|---:|---:|");
    let time = |s: &Spread| format!("{} ({}..{})", us(s.median), us(s.min), us(s.max));
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {:.0} |",
            r.particles,
            r.plain_bytes,
            r.packed_bytes,
            r.f32_bytes,
            time(&r.plain),
            time(&r.packed),
            time(&r.f32),
            r.plain.median / r.packed.median,
        );
    }
    let _ = writeln!(
        out,
        "\nEncode time per message, with velocities, into a reused buffer: the median (min..max) \
         of {repeats} timed batches of about {} ms each, after a calibrating batch.",
        BATCH_SECONDS * 1e3
    );
    // Bytes a second: what one subscriber receives at the default state rate, and the most
    // one publisher thread can encode (bytes over the median encode time).
    let rate_hz = crate::daemon::config::Publish::default().state_hz;
    let _ = writeln!(
        out,
        "\n| particles | MB a second at {rate_hz:.0} Hz: plain / packed / f32 | most one core encodes, MB a second: plain / packed / f32 |"
    );
    let _ = writeln!(out, "|---:|---:|---:|");
    let mb = |bytes: usize, hz: f64| match bytes as f64 * hz / 1e6 {
        mb if mb >= 100.0 => format!("{mb:.0}"),
        mb => format!("{mb:.1}"),
    };
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} / {} / {} | {} / {} / {} |",
            r.particles,
            mb(r.plain_bytes, rate_hz),
            mb(r.packed_bytes, rate_hz),
            mb(r.f32_bytes, rate_hz),
            mb(r.plain_bytes, 1.0 / r.plain.median),
            mb(r.packed_bytes, 1.0 / r.packed.median),
            mb(r.f32_bytes, 1.0 / r.f32.median),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{decode, PackedState, State};

    #[test]
    fn both_encodings_of_the_bench_state_say_the_same_and_have_the_sizes_reported() {
        let rows = measure(&[10], 1).expect("measures");
        let r = &rows[0];
        // Plain: fixmap, "tick" u32, "t" f64, "x" and "v" arrays of 10 fixarrays of three
        // float64 (28 bytes a particle each).
        assert_eq!(r.plain_bytes, 1 + 5 + 5 + 2 + 9 + 2 + 1 + 280 + 2 + 1 + 280);
        // Packed: fixmap, tick, t, "n" 10, "dtype" "f64", "x" and "v" bin 8 of 240 bytes.
        assert_eq!(
            r.packed_bytes,
            1 + 5 + 5 + 2 + 9 + 2 + 1 + 6 + 4 + 2 + 2 + 240 + 2 + 2 + 240
        );
        // f32: the same with "f32" and bin 8 of 120 bytes.
        assert_eq!(r.f32_bytes, r.packed_bytes - 2 * 120);
        assert!(r.plain.median > 0.0 && r.packed.median > 0.0 && r.f32.median > 0.0);

        let frame = frame(10);
        let plain: State = decode(&crate::protocol::encode(&frame.view(true))).unwrap();
        let mut packer = Packer::default();
        let packed: PackedState = decode(
            packer
                .encode(Dtype::F64, frame.tick, frame.t, &frame.x, Some(&frame.v))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(packed.unpack().unwrap(), plain);
        let table = markdown(&rows, 1);
        assert!(table.starts_with("| particles |"), "{table}");
        assert_eq!(table.lines().filter(|l| l.starts_with("| 10 |")).count(), 2);
        let rate = table
            .lines()
            .filter(|l| l.starts_with("| 10 |"))
            .nth(1)
            .expect("the bytes a second");
        let at_60 = |bytes: usize| format!("{:.1}", bytes as f64 * 60.0 / 1e6);
        assert!(
            rows[0].plain_bytes * 60 < 100_000_000,
            "ten particles: under 100 MB a second"
        );
        let want = format!(
            "| 10 | {} / {} / {} |",
            at_60(rows[0].plain_bytes),
            at_60(rows[0].packed_bytes),
            at_60(rows[0].f32_bytes)
        );
        assert!(rate.starts_with(&want), "{rate} against {want}");
    }
}
