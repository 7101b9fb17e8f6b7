//! `P/state/packed`, the protocol addition `state.packed`: the State of `P/state` with its
//! arrays as little-endian `f64` bytes in MessagePack binaries instead of arrays of arrays, so
//! the daemon writes 3n numbers with one copy and a client reads them with one
//! (`numpy.frombuffer(x, "<f8").reshape(-1, 3)`). `P/state/packed/f32` (the addition
//! `state.packed.f32`) is the same with the values rounded to `f32`, at half the bytes, for
//! drawing large scenes (`"<f4"`).
//!
//! The daemon writes it from a [`Packer`] (a reused buffer, no per-message allocation once
//! the buffer has grown); a client decodes [`PackedState`] with [`decode`](super::decode) and
//! turns it into the plain [`State`] with [`PackedState::unpack`], bit for bit.

use std::fmt;

use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::{encode_into, Error, ProtocolError, State, Vec3};

/// The name `info.additions` lists when the daemon publishes `P/state/packed`.
pub const ADDITION: &str = "state.packed";

/// The name `info.additions` lists when the daemon publishes `P/state/packed/f32`.
pub const ADDITION_F32: &str = "state.packed.f32";

/// The `dtype` of the arrays: little-endian IEEE 754 binary64.
pub const DTYPE_F64: &str = "f64";

/// The `dtype` of the arrays: little-endian IEEE 754 binary32, each value rounded to nearest.
pub const DTYPE_F32: &str = "f32";

/// The element type of a packed state's arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F64,
    F32,
}

impl Dtype {
    /// Its name in the `dtype` field.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F64 => DTYPE_F64,
            Dtype::F32 => DTYPE_F32,
        }
    }

    /// The dtype named `name`, if this code knows it.
    pub fn from_name(name: &str) -> Option<Dtype> {
        [Dtype::F64, Dtype::F32]
            .into_iter()
            .find(|d| d.name() == name)
    }

    /// Bytes of one particle's vector.
    fn vec3_bytes(self) -> usize {
        match self {
            Dtype::F64 => 24,
            Dtype::F32 => 12,
        }
    }
}

/// `P/state/packed` as a client decodes it.
///
/// `x` holds `3 n` little-endian `f64`, particle by particle (x, y, z of particle 0, then
/// particle 1, ...), `24 n` bytes; `v` the same for velocities, absent when
/// `publish.velocities = false`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PackedState {
    pub tick: u64,
    pub t: f64,
    /// Particles.
    pub n: u32,
    /// The element type of `x` and `v`: [`DTYPE_F64`] on `P/state/packed`, [`DTYPE_F32`] on
    /// `P/state/packed/f32`.
    pub dtype: String,
    pub x: Bin,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v: Option<Bin>,
}

impl PackedState {
    /// The plain [`State`] this message packs, bit for bit (`f32` values widened, which is
    /// exact); `bad_request` if `dtype` is not one this code knows or an array's length is
    /// not `24 n` (`12 n` for `f32`) bytes.
    pub fn unpack(&self) -> Result<State, Error> {
        let Some(dtype) = Dtype::from_name(&self.dtype) else {
            return Err(Error::bad_request(format!(
                "packed state: unknown dtype {:?} (expected {DTYPE_F64:?} or {DTYPE_F32:?})",
                self.dtype
            )));
        };
        let n = self.n as usize;
        let x = unpack_array("x", &self.x.0, n, dtype)?;
        let v = match &self.v {
            Some(v) => Some(unpack_array("v", &v.0, n, dtype)?),
            None => None,
        };
        Ok(State {
            tick: self.tick,
            t: self.t,
            x,
            v,
        })
    }
}

fn unpack_array(name: &str, bytes: &[u8], n: usize, dtype: Dtype) -> Result<Vec<Vec3>, Error> {
    let size = dtype.vec3_bytes();
    if n.checked_mul(size) != Some(bytes.len()) {
        return Err(Error::bad_request(format!(
            "packed state: `{name}` has {} bytes, expected {n} particles x {size}",
            bytes.len()
        )));
    }
    let float = |b: &[u8]| match dtype {
        Dtype::F64 => f64::from_le_bytes(b.try_into().unwrap_or_default()),
        Dtype::F32 => f64::from(f32::from_le_bytes(b.try_into().unwrap_or_default())),
    };
    let w = size / 3;
    Ok(bytes
        .chunks_exact(size)
        .map(|p| [float(&p[..w]), float(&p[w..2 * w]), float(&p[2 * w..])])
        .collect())
}

/// A MessagePack binary (bin 8, 16 or 32), owned. Only a binary decodes into it, never an
/// array of integers.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Bin(pub Vec<u8>);

impl Serialize for Bin {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

impl<'de> Deserialize<'de> for Bin {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Bin;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a binary")
            }
            fn visit_bytes<E: de::Error>(self, b: &[u8]) -> Result<Bin, E> {
                Ok(Bin(b.to_vec()))
            }
            fn visit_byte_buf<E: de::Error>(self, b: Vec<u8>) -> Result<Bin, E> {
                Ok(Bin(b))
            }
        }
        d.deserialize_byte_buf(V)
    }
}

/// A binary borrowed from the state being encoded.
struct BinRef<'a>(&'a [u8]);

impl Serialize for BinRef<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(self.0)
    }
}

/// What [`Packer`] encodes: [`PackedState`]'s fields, borrowed.
#[derive(Serialize)]
struct PackedView<'a> {
    tick: u64,
    t: f64,
    n: u32,
    dtype: &'static str,
    x: BinRef<'a>,
    #[serde(skip_serializing_if = "Option::is_none")]
    v: Option<BinRef<'a>>,
}

/// Encodes packed states into a buffer it keeps from one message to the next.
///
/// On a little-endian host the `f64` arrays go from the caller's `[[f64; 3]]` to the buffer in
/// one `memcpy` each (a byte view, `bytemuck::cast_slice`); a big-endian host swaps the bytes
/// through two scratch buffers the packer also keeps, and `f32` arrays are rounded into two
/// more.
#[derive(Debug, Default)]
pub struct Packer {
    buf: Vec<u8>,
    scratch_x: Vec<u8>,
    scratch_v: Vec<u8>,
    single_x: Vec<f32>,
    single_v: Vec<f32>,
}

impl Packer {
    /// The packed state of `x` (and `v`) at `tick`, `t`, its arrays of `dtype`: valid until
    /// the next call.
    pub fn encode(
        &mut self,
        dtype: Dtype,
        tick: u64,
        t: f64,
        x: &[Vec3],
        v: Option<&[Vec3]>,
    ) -> Result<&[u8], ProtocolError> {
        let n = u32::try_from(x.len()).map_err(|_| ProtocolError::Unencodable {
            what: "PackedState",
            error: rmp_serde::encode::Error::Syntax(format!(
                "{} particles do not fit in `n` (u32)",
                x.len()
            )),
        })?;
        let view = PackedView {
            tick,
            t,
            n,
            dtype: dtype.name(),
            x: BinRef(le_bytes(x, dtype, &mut self.scratch_x, &mut self.single_x)),
            v: v.map(|v| BinRef(le_bytes(v, dtype, &mut self.scratch_v, &mut self.single_v))),
        };
        self.buf.clear();
        encode_into(&view, &mut self.buf)?;
        Ok(&self.buf)
    }
}

/// `values` as little-endian bytes of `dtype`: for `f64` a view of them where that is the
/// host's order, else written into `scratch`; for `f32`, rounded to nearest into `single`.
fn le_bytes<'a>(
    values: &'a [Vec3],
    dtype: Dtype,
    scratch: &'a mut Vec<u8>,
    single: &'a mut Vec<f32>,
) -> &'a [u8] {
    let flat = values.iter().flatten();
    match dtype {
        Dtype::F64 if cfg!(target_endian = "little") => bytemuck::cast_slice(values),
        Dtype::F64 => {
            scratch.clear();
            flat.for_each(|c| scratch.extend_from_slice(&c.to_le_bytes()));
            scratch
        }
        Dtype::F32 => {
            // Rounded into `f32`s whose bits are little-endian, then viewed as bytes: a loop
            // the compiler vectorizes.
            single.clear();
            single.extend(flat.map(|&c| f32::from_bits((c as f32).to_bits().to_le())));
            bytemuck::cast_slice(single)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{decode, encode};
    use super::*;

    /// Values whose bits a careless conversion would change: signed zero, subnormals, the
    /// extremes, and numbers with no short decimal form.
    fn awkward(n: usize) -> Vec<Vec3> {
        let special = [
            -0.0,
            f64::MIN_POSITIVE / 3.0,
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            1.0 / 3.0,
            -std::f64::consts::PI * 1e-300,
        ];
        (0..n)
            .map(|i| {
                let f = |k: usize| {
                    let j = 3 * i + k;
                    special
                        .get(j)
                        .copied()
                        .unwrap_or((j as f64).sqrt() * 1e-3 - 7.0)
                };
                [f(0), f(1), f(2)]
            })
            .collect()
    }

    fn bits(values: &[Vec3]) -> Vec<u64> {
        values.iter().flatten().map(|c| c.to_bits()).collect()
    }

    #[test]
    fn packed_states_unpack_to_the_plain_state_bit_for_bit() {
        let mut packer = Packer::default();
        for (n, velocities) in [(0, true), (1, true), (5, false), (1000, true)] {
            let x = awkward(n);
            let v: Vec<Vec3> = awkward(n + 1)[1..].to_vec();
            let plain = State {
                tick: 42 + n as u64,
                t: 0.042 + n as f64,
                x: x.clone(),
                v: velocities.then(|| v.clone()),
            };
            let packed = packer
                .encode(
                    Dtype::F64,
                    plain.tick,
                    plain.t,
                    &x,
                    velocities.then_some(&v[..]),
                )
                .expect("encodes")
                .to_vec();
            let decoded: PackedState = decode(&packed).expect("a PackedState decodes");
            assert_eq!(decoded.n as usize, n);
            assert_eq!(decoded.dtype, "f64");
            assert_eq!(decoded.x.0.len(), 24 * n);
            let back = decoded.unpack().expect("unpacks");
            assert_eq!(
                (back.tick, back.t.to_bits()),
                (plain.tick, plain.t.to_bits())
            );
            assert_eq!(bits(&back.x), bits(&plain.x));
            assert_eq!(back.v.as_deref().map(bits), plain.v.as_deref().map(bits));
            // ...and against the plain encoding as a client decodes it.
            let plain_back: State = decode(&encode(&plain)).expect("a State decodes");
            assert_eq!(bits(&back.x), bits(&plain_back.x));

            // The arrays are the bytes of the values, little-endian, in order.
            let le: Vec<u8> = x.iter().flatten().flat_map(|c| c.to_le_bytes()).collect();
            assert_eq!(decoded.x.0, le);
            // Encoding the decoded message again gives the same payload.
            assert_eq!(encode(&decoded), packed);
        }
    }

    #[test]
    fn f32_states_hold_each_value_rounded_to_nearest_in_half_the_bytes() {
        let mut packer = Packer::default();
        let x = awkward(40);
        let v: Vec<Vec3> = awkward(41)[1..].to_vec();
        let packed = packer
            .encode(Dtype::F32, 9, 0.25, &x, Some(&v))
            .expect("encodes")
            .to_vec();
        let decoded: PackedState = decode(&packed).expect("a PackedState decodes");
        assert_eq!(
            (decoded.dtype.as_str(), decoded.x.0.len()),
            ("f32", 12 * 40)
        );
        let le: Vec<u8> = x
            .iter()
            .flatten()
            .flat_map(|&c| (c as f32).to_le_bytes())
            .collect();
        assert_eq!(decoded.x.0, le);
        let back = decoded.unpack().expect("unpacks");
        let rounded = |a: &[Vec3]| -> Vec<u64> {
            a.iter()
                .flatten()
                .map(|&c| f64::from(c as f32).to_bits())
                .collect()
        };
        assert_eq!(bits(&back.x), rounded(&x));
        assert_eq!(back.v.as_deref().map(bits), Some(rounded(&v)));
        // Rounded to nearest: within half an f32 ulp of every finite value in range.
        for (&got, &want) in back.x.iter().flatten().zip(x.iter().flatten()) {
            if want.abs() < f64::from(f32::MAX) && want.abs() > 1e-30 {
                assert!((got - want).abs() <= want.abs() * f64::from(f32::EPSILON) / 2.0);
            }
        }
        assert_eq!(encode(&decoded), packed);
    }

    #[test]
    fn the_payload_is_a_map_with_binaries() {
        let mut packer = Packer::default();
        let payload = packer
            .encode(Dtype::F64, 7, 0.5, &[[1.0, 2.0, 3.0]], None)
            .expect("encodes")
            .to_vec();
        // fixmap of 5 (tick, t, n, dtype, x; no v), then "tick".
        assert_eq!(&payload[..6], &[0x85, 0xa4, b't', b'i', b'c', b'k']);
        // `x`: bin 8 of 24 bytes, then 1.0 as little-endian f64.
        let at = payload
            .windows(4)
            .position(|w| w == [0xa1, b'x', 0xc4, 24])
            .expect("x is a bin 8 of 24 bytes");
        assert_eq!(&payload[at + 4..at + 12], &1.0f64.to_le_bytes());
        assert_eq!(payload.len(), at + 4 + 24);
    }

    #[test]
    fn malformed_packed_states_are_refused_not_trusted() {
        let good = PackedState {
            tick: 1,
            t: 0.1,
            n: 2,
            dtype: "f64".into(),
            x: Bin(vec![0; 48]),
            v: Some(Bin(vec![0; 48])),
        };
        assert!(good.unpack().is_ok());
        let cases = [
            PackedState {
                n: 3,
                ..good.clone()
            },
            PackedState {
                n: u32::MAX,
                ..good.clone()
            },
            PackedState {
                x: Bin(vec![0; 47]),
                ..good.clone()
            },
            PackedState {
                v: Some(Bin(vec![])),
                ..good.clone()
            },
            PackedState {
                dtype: "f32".into(),
                ..good.clone()
            },
        ];
        for bad in cases {
            let err = bad.unpack().expect_err("refused");
            assert_eq!(err.code, super::super::Code::BadRequest, "{err}");
        }
        // An unknown dtype, with lengths that would do for f64 (48) and for f32 (24): refused
        // for the dtype alone.
        for bytes in [48, 24] {
            let bad = PackedState {
                dtype: "f16".into(),
                x: Bin(vec![0; bytes]),
                v: Some(Bin(vec![0; bytes])),
                ..good.clone()
            };
            let err = bad.unpack().expect_err("an unknown dtype is refused");
            assert_eq!(err.code, super::super::Code::BadRequest, "{err}");
            assert!(err.to_string().contains("f16"), "names the dtype: {err}");
        }
        // An array of integers is not a binary.
        let doc = serde_json::json!({"tick": 1, "t": 0.1, "n": 0, "dtype": "f64", "x": []});
        let err = decode::<PackedState>(&rmp_serde::to_vec_named(&doc).expect("encodes"))
            .expect_err("x must be a binary");
        assert!(err.to_string().contains("a binary"), "{err}");
    }
}
