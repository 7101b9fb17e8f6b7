//! The implicit step's system matrix A = M - g df/dv - g^2 df/dx, with the solver
//! Jacobians (`JacobianMode::Solver`): assembled in one pass over the springs and one over
//! the particles into a pattern built once per topology, and multiplied row by row.
//!
//! A spring's four blocks are one matrix: in solver mode df_a/dx_a is symmetric and the
//! off-diagonal blocks are its negative, so a spring contributes B = -(g Kv + g^2 Kx) to
//! both diagonal blocks and -B to both off-diagonal ones, with
//!
//!   B = alpha I + beta n n^T,  alpha = g^2 ks s,  beta = g kd + g^2 ks (1 - s),
//!
//! n the spring's direction and s = max(0, 1 - r/l) its clamped transverse stretch. So one
//! [`EdgeBlock`] (n, alpha, beta) per spring stands for all four, and B x costs a dot
//! product and two scaled additions. The other forces' Jacobians are diagonal (drag, wind,
//! penalty forces, fields, mouse springs) and are folded into the diagonal blocks.
//!
//! Every row is computed by gathering over the row's own springs, in a fixed order, so the
//! rows can be computed in any order or in parallel with the same arithmetic
//! ([`Lanes`]), and a product fuses its dot product.

use crate::sim::lanes::{chunks, Lanes};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};

/// One spring's block B = alpha I + beta n n^T (zero for a spring of no length).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EdgeBlock {
    pub n: Vec3,
    pub alpha: f64,
    pub beta: f64,
}

impl EdgeBlock {
    /// B x.
    #[inline(always)]
    pub fn apply(&self, x: &Vec3) -> Vec3 {
        self.alpha * x + (self.beta * self.n.dot(x)) * self.n
    }

    /// B as a 3x3 matrix.
    #[inline]
    pub fn matrix(&self) -> Mat3 {
        Mat3::identity() * self.alpha + (self.n * self.n.transpose()) * self.beta
    }
}

/// One entry of a row: the spring's other particle and the spring's edge index, with the
/// row's side in the top bit (set when the row is the spring's second particle, b).
#[derive(Clone, Copy, Debug)]
struct Entry {
    other: u32,
    edge: u32,
}

const SIDE_B: u32 = 1 << 31;

/// A = M - g Jv - g^2 Jx over a system's particles and springs, its block-Jacobi
/// preconditioner, and the product Jx w the right-hand side needs.
#[derive(Clone, Debug)]
pub struct SystemMatrix {
    /// The springs' blocks, one per edge of the system's pattern.
    pub blocks: Vec<EdgeBlock>,
    /// Per edge: df_a/dx_a (w_a - w_b), the spring's part of (Jx w) at a (minus it at b).
    pub jxw_edge: Vec<Vec3>,
    /// Per particle: the offset into `entries` where its row starts (n + 1 of them).
    row_start: Vec<u32>,
    entries: Vec<Entry>,
    /// The diagonal blocks, and their inverses (the preconditioner).
    pub diag: Vec<Mat3>,
    pub inv_diag: Vec<Mat3>,
    /// The diagonal Jacobian blocks of the forces other than springs, when there are any.
    pub own_jx: BlockSparse,
    pub own_jv: BlockSparse,
    partials: Vec<f64>,
    /// Scratch for the springs' pass (sized for the most edges).
    pub partials_for_springs: Vec<f64>,
}

impl SystemMatrix {
    /// The pattern of `n` particles coupled by `edges` (one per spring, in the system's
    /// order), all blocks zero.
    pub fn new(n: usize, edges: &[[u32; 2]]) -> Self {
        let mut count = vec![0u32; n + 1];
        for &[a, b] in edges {
            count[a as usize] += 1;
            count[b as usize] += 1;
        }
        let mut row_start = vec![0u32; n + 1];
        for i in 0..n {
            row_start[i + 1] = row_start[i] + count[i];
        }
        let mut fill = row_start.clone();
        let mut entries = vec![Entry { other: 0, edge: 0 }; 2 * edges.len()];
        // Edge order within each row: the row's entries are gathered in edge order.
        for (e, &[a, b]) in edges.iter().enumerate() {
            let e = e as u32;
            entries[fill[a as usize] as usize] = Entry { other: b, edge: e };
            fill[a as usize] += 1;
            entries[fill[b as usize] as usize] = Entry {
                other: a,
                edge: e | SIDE_B,
            };
            fill[b as usize] += 1;
        }
        SystemMatrix {
            blocks: vec![EdgeBlock::default(); edges.len()],
            jxw_edge: vec![Vec3::zeros(); edges.len()],
            row_start,
            entries,
            diag: vec![Mat3::zeros(); n],
            inv_diag: vec![Mat3::identity(); n],
            own_jx: BlockSparse::new(n, &[]),
            own_jv: BlockSparse::new(n, &[]),
            partials: vec![0.0; chunks(n.max(edges.len())).max(1)],
            partials_for_springs: vec![0.0; chunks(edges.len()).max(1)],
        }
    }

    pub fn dim(&self) -> usize {
        self.diag.len()
    }

    pub fn edges(&self) -> usize {
        self.blocks.len()
    }

    /// The particle pass of the assembly, once the springs' blocks are in `blocks` (and
    /// `jxw_edge` when `w` is given): the diagonal blocks
    /// A_ii = m_i I + sum of the row's B + (-g Jv_ii - g^2 Jx_ii of the other forces, when
    /// `own`), their inverses, and, when `w` is given, jxw = Jx w.
    pub fn finish(
        &mut self,
        mass: &[f64],
        g: f64,
        own: bool,
        w: Option<(&[Vec3], &mut [Vec3])>,
        lanes: &Lanes,
    ) {
        let g2 = g * g;
        let SystemMatrix {
            blocks,
            jxw_edge,
            row_start,
            entries,
            diag,
            inv_diag,
            own_jx,
            own_jv,
            partials,
            ..
        } = self;
        let (blocks, jxw_edge, row_start, entries) = (&*blocks, &*jxw_edge, &*row_start, &*entries);
        let (own_jx, own_jv) = (&*own_jx, &*own_jv);
        let row = |i: usize| &entries[row_start[i] as usize..row_start[i + 1] as usize];
        // The diagonal block, and the inverse of the one the blocks make with their
        // transverse stretch clamped at zero (alpha_c = max(alpha, 0), beta_c = beta +
        // alpha - alpha_c): symmetric positive definite even where A is not, so that it
        // can precondition CG on an exact-curvature matrix.
        let diagonal = |i: usize| {
            let mut d = Mat3::identity() * mass[i];
            let mut clamped = 0.0;
            for entry in row(i) {
                let b = &blocks[(entry.edge & !SIDE_B) as usize];
                d += b.matrix();
                if b.alpha < 0.0 {
                    // The clamped block minus this one: -alpha I + alpha n n^T.
                    clamped += 1.0;
                }
            }
            if own {
                d -= g * own_jv.diag[i] + g2 * own_jx.diag[i];
            }
            let mut p = d;
            if clamped > 0.0 {
                for entry in row(i) {
                    let b = &blocks[(entry.edge & !SIDE_B) as usize];
                    if b.alpha < 0.0 {
                        p += (b.n * b.n.transpose() - Mat3::identity()) * b.alpha;
                    }
                }
            }
            (d, p)
        };
        let invert = |d: &Mat3| {
            d.try_inverse().unwrap_or_else(|| {
                Mat3::from_diagonal(&d.diagonal().map(|e| if e != 0.0 { 1.0 / e } else { 1.0 }))
            })
        };
        match w {
            Some((w, jxw)) => {
                lanes.map3(diag, inv_diag, jxw, partials, |rows, d, inv, out| {
                    for (k, i) in rows.enumerate() {
                        let (di, pi) = diagonal(i);
                        d[k] = di;
                        inv[k] = invert(&pi);
                        let mut sum = if own {
                            own_jx.diag[i] * w[i]
                        } else {
                            Vec3::zeros()
                        };
                        for entry in row(i) {
                            let q = jxw_edge[(entry.edge & !SIDE_B) as usize];
                            if entry.edge & SIDE_B == 0 {
                                sum += q;
                            } else {
                                sum -= q;
                            }
                        }
                        out[k] = sum;
                    }
                    0.0
                });
            }
            None => {
                lanes.map2(diag, inv_diag, partials, |rows, d, inv| {
                    for (k, i) in rows.enumerate() {
                        let (di, pi) = diagonal(i);
                        d[k] = di;
                        inv[k] = invert(&pi);
                    }
                    0.0
                });
            }
        }
    }

    /// y = A x, and returns x . y.
    pub fn mul(&mut self, x: &[Vec3], y: &mut [Vec3], lanes: &Lanes) -> f64 {
        let SystemMatrix {
            blocks,
            row_start,
            entries,
            diag,
            partials,
            ..
        } = self;
        let (blocks, row_start, entries, diag) = (&*blocks, &*row_start, &*entries, &*diag);
        lanes.map(y, partials, |rows, out| {
            let mut dot = 0.0;
            for (k, i) in rows.enumerate() {
                let xi = x[i];
                let mut yi = diag[i] * xi;
                for entry in &entries[row_start[i] as usize..row_start[i + 1] as usize] {
                    yi -= blocks[(entry.edge & !SIDE_B) as usize].apply(&x[entry.other as usize]);
                }
                dot += xi.dot(&yi);
                out[k] = yi;
            }
            dot
        })
    }

    /// The largest entry of any diagonal block.
    pub fn max_diagonal(&self) -> f64 {
        self.diag
            .iter()
            .map(|a| a.amax())
            .fold(f64::MIN_POSITIVE, f64::max)
    }

    /// The matrix as a block-sparse one with the same pattern (for tests and diagnostics).
    pub fn to_block_sparse(&self, edges: &[[u32; 2]]) -> BlockSparse {
        let mut m = BlockSparse::new(self.dim(), edges);
        m.diag.copy_from_slice(&self.diag);
        for (e, b) in self.blocks.iter().enumerate() {
            m.upper[e] = -b.matrix();
            m.lower[e] = -b.matrix();
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::lanes::CHUNK;

    fn sample(n: usize) -> (SystemMatrix, Vec<[u32; 2]>) {
        let edges: Vec<[u32; 2]> = (0..n as u32 - 1)
            .map(|i| [i, i + 1])
            .chain((0..n as u32 - 3).map(|i| [i + 3, i]))
            .collect();
        let mut a = SystemMatrix::new(n, &edges);
        for (e, b) in a.blocks.iter_mut().enumerate() {
            let f = e as f64;
            *b = EdgeBlock {
                n: Vec3::new(f.sin(), f.cos(), 0.3).normalize(),
                alpha: 0.1 + 0.01 * f,
                beta: 0.5 + (f * 0.7).cos().abs(),
            };
        }
        let mass: Vec<f64> = (0..n).map(|i| 1.0 + 0.1 * i as f64).collect();
        a.finish(&mass, 0.1, false, None, &Lanes::serial());
        (a, edges)
    }

    #[test]
    fn the_product_is_the_dense_product_and_its_dot() {
        let n = 2 * CHUNK + 9;
        let (mut a, edges) = sample(n);
        let dense = a.to_block_sparse(&edges).to_dense();
        let x: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new((i as f64).sin(), 1.0, -(i as f64 * 0.3).cos()))
            .collect();
        let mut y = vec![Vec3::zeros(); n];
        let dot = a.mul(&x, &mut y, &Lanes::serial());
        let flat: Vec<f64> = x.iter().flat_map(|v| v.iter().copied()).collect();
        let mut expect_dot = 0.0;
        for r in 0..3 * n {
            let expect: f64 = (0..3 * n).map(|c| dense[r][c] * flat[c]).sum();
            assert!((y[r / 3][r % 3] - expect).abs() < 1e-12 * (1.0 + expect.abs()));
            expect_dot += flat[r] * expect;
        }
        assert!((dot - expect_dot).abs() < 1e-10 * expect_dot.abs());
        // The same on a pool, bit for bit.
        let mut y2 = vec![Vec3::zeros(); n];
        let dot2 = a.mul(&x, &mut y2, &Lanes::new(3).unwrap());
        assert_eq!(dot.to_bits(), dot2.to_bits());
        assert_eq!(y, y2);
    }

    #[test]
    fn diagonal_blocks_sum_the_rows_springs_and_are_inverted() {
        let (a, edges) = sample(12);
        for i in 0..12 {
            let mut d = Mat3::identity() * (1.0 + 0.1 * i as f64);
            for (e, &[p, q]) in edges.iter().enumerate() {
                if p as usize == i || q as usize == i {
                    d += a.blocks[e].matrix();
                }
            }
            assert!((a.diag[i] - d).amax() < 1e-13, "row {i}");
            assert!((a.inv_diag[i] * a.diag[i] - Mat3::identity()).amax() < 1e-12);
        }
    }
}
