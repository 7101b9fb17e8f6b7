//! Deterministic data parallelism for the implicit solve.
//!
//! Work is cut into fixed-size chunks of rows (never into one piece per thread), every
//! chunk does its rows' arithmetic in row order, and every reduction adds the chunks'
//! partial sums in chunk order. The serial path runs the same chunks one after another,
//! so a step's arithmetic, and its result bit for bit, is the same on one thread or many:
//! a replay stays exact whatever `solver_threads` it runs with.

use std::ops::Range;
use std::sync::Arc;

/// Rows (particles, or springs) per chunk.
pub const CHUNK: usize = 256;

/// What one chunk returns: its part of one or more sums.
pub trait Partial: Copy + Send + Default {
    fn add(self, other: Self) -> Self;
}

impl Partial for f64 {
    #[inline]
    fn add(self, other: f64) -> f64 {
        self + other
    }
}

impl Partial for [f64; 2] {
    #[inline]
    fn add(self, other: [f64; 2]) -> [f64; 2] {
        [self[0] + other[0], self[1] + other[1]]
    }
}

impl Partial for () {
    #[inline]
    fn add(self, _: ()) {}
}

/// How many chunks `len` rows make.
#[inline]
pub fn chunks(len: usize) -> usize {
    len.div_ceil(CHUNK)
}

/// Most threads `solver_threads` accepts.
pub const MAX_THREADS: u32 = 64;

/// The threads a solve runs on: the calling thread alone, or a pool of its own.
#[derive(Clone, Default)]
pub struct Lanes {
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for Lanes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Lanes({})", self.threads())
    }
}

/// A pool that could not be started.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("could not start {threads} solver threads: {reason}")]
pub struct LanesError {
    pub threads: u32,
    pub reason: String,
}

impl Lanes {
    /// The calling thread alone.
    pub fn serial() -> Self {
        Lanes { pool: None }
    }

    /// `threads` threads (1 or 0: the calling thread alone).
    pub fn new(threads: u32) -> Result<Self, LanesError> {
        if threads <= 1 {
            return Ok(Lanes::serial());
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads as usize)
            .thread_name(|i| format!("particled-solve-{i}"))
            .build()
            .map(|pool| Lanes {
                pool: Some(Arc::new(pool)),
            })
            .map_err(|e| LanesError {
                threads,
                reason: e.to_string(),
            })
    }

    pub fn threads(&self) -> u32 {
        self.pool
            .as_ref()
            .map_or(1, |p| p.current_num_threads() as u32)
    }

    /// Runs `f(rows, out_chunk)` over `out` in chunks of [`CHUNK`] rows, each chunk's
    /// return value into `partials` (one per chunk), and returns their sum in chunk order.
    #[inline]
    pub fn map<T, P, F>(&self, out: &mut [T], partials: &mut [P], f: F) -> P
    where
        T: Send,
        P: Partial,
        F: Fn(Range<usize>, &mut [T]) -> P + Sync,
    {
        let partials = &mut partials[..chunks(out.len())];
        match &self.pool {
            None => {
                for (c, (o, s)) in out.chunks_mut(CHUNK).zip(partials.iter_mut()).enumerate() {
                    *s = f(c * CHUNK..c * CHUNK + o.len(), o);
                }
            }
            Some(pool) => {
                use rayon::prelude::*;
                pool.install(|| {
                    out.par_chunks_mut(CHUNK)
                        .zip(partials.par_iter_mut())
                        .enumerate()
                        .for_each(|(c, (o, s))| *s = f(c * CHUNK..c * CHUNK + o.len(), o));
                });
            }
        }
        sum(partials)
    }

    /// As [`Lanes::map`], with two outputs chunked alike (they have the same length).
    #[inline]
    pub fn map2<T, U, P, F>(&self, a: &mut [T], b: &mut [U], partials: &mut [P], f: F) -> P
    where
        T: Send,
        U: Send,
        P: Partial,
        F: Fn(Range<usize>, &mut [T], &mut [U]) -> P + Sync,
    {
        debug_assert_eq!(a.len(), b.len());
        let partials = &mut partials[..chunks(a.len())];
        match &self.pool {
            None => {
                for (c, ((x, y), s)) in a
                    .chunks_mut(CHUNK)
                    .zip(b.chunks_mut(CHUNK))
                    .zip(partials.iter_mut())
                    .enumerate()
                {
                    *s = f(c * CHUNK..c * CHUNK + x.len(), x, y);
                }
            }
            Some(pool) => {
                use rayon::prelude::*;
                pool.install(|| {
                    a.par_chunks_mut(CHUNK)
                        .zip(b.par_chunks_mut(CHUNK))
                        .zip(partials.par_iter_mut())
                        .enumerate()
                        .for_each(|(c, ((x, y), s))| *s = f(c * CHUNK..c * CHUNK + x.len(), x, y));
                });
            }
        }
        sum(partials)
    }
    /// As [`Lanes::map`], with three outputs chunked alike (they have the same length).
    #[inline]
    pub fn map3<T, U, V, P, F>(
        &self,
        a: &mut [T],
        b: &mut [U],
        c: &mut [V],
        partials: &mut [P],
        f: F,
    ) -> P
    where
        T: Send,
        U: Send,
        V: Send,
        P: Partial,
        F: Fn(Range<usize>, &mut [T], &mut [U], &mut [V]) -> P + Sync,
    {
        debug_assert!(a.len() == b.len() && a.len() == c.len());
        let partials = &mut partials[..chunks(a.len())];
        match &self.pool {
            None => {
                for (k, (((x, y), z), s)) in a
                    .chunks_mut(CHUNK)
                    .zip(b.chunks_mut(CHUNK))
                    .zip(c.chunks_mut(CHUNK))
                    .zip(partials.iter_mut())
                    .enumerate()
                {
                    *s = f(k * CHUNK..k * CHUNK + x.len(), x, y, z);
                }
            }
            Some(pool) => {
                use rayon::prelude::*;
                pool.install(|| {
                    a.par_chunks_mut(CHUNK)
                        .zip(b.par_chunks_mut(CHUNK))
                        .zip(c.par_chunks_mut(CHUNK))
                        .zip(partials.par_iter_mut())
                        .enumerate()
                        .for_each(|(k, (((x, y), z), s))| {
                            *s = f(k * CHUNK..k * CHUNK + x.len(), x, y, z)
                        });
                });
            }
        }
        sum(partials)
    }
}

/// The partial sums in chunk order.
#[inline]
fn sum<P: Partial>(partials: &[P]) -> P {
    partials.iter().fold(P::default(), |acc, &s| acc.add(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_thread_count_gives_the_same_sum_bit_for_bit() {
        // Values whose sum depends on the order of the additions.
        let n = 10 * CHUNK + 17;
        let values: Vec<f64> = (0..n)
            .map(|i| ((i as f64) * 0.37).sin() * 1e8f64.powf((i % 5) as f64 - 2.0))
            .collect();
        let mut partials = vec![0.0f64; chunks(n)];
        let run = |lanes: &Lanes, partials: &mut [f64]| {
            let mut out = vec![0.0; n];
            let s = lanes.map(&mut out, partials, |rows, o| {
                let mut acc = 0.0;
                for (k, i) in rows.enumerate() {
                    o[k] = 2.0 * values[i];
                    acc += values[i];
                }
                acc
            });
            (s, out)
        };
        let (serial, out) = run(&Lanes::serial(), &mut partials);
        for threads in [2, 3, 7] {
            let (parallel, out_p) = run(&Lanes::new(threads).unwrap(), &mut partials);
            assert_eq!(serial.to_bits(), parallel.to_bits(), "{threads} threads");
            assert_eq!(out, out_p);
        }
        // And the chunked sum is the sum (to rounding).
        let plain: f64 = values.iter().sum();
        assert!((serial - plain).abs() <= 1e-6 * values.iter().map(|v| v.abs()).sum::<f64>());
    }

    #[test]
    fn one_thread_is_the_serial_path() {
        assert_eq!(Lanes::new(1).unwrap().threads(), 1);
        assert_eq!(Lanes::new(0).unwrap().threads(), 1);
        assert_eq!(Lanes::new(3).unwrap().threads(), 3);
    }
}
