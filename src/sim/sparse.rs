//! Block-sparse matrices of 3x3 blocks, shaped by the force couplings of a particle system.

use super::{Mat3, Vec3};

/// An n x n matrix of 3x3 blocks: every diagonal block, plus one pair of off-diagonal blocks
/// (i, j) and (j, i) per coupling edge. The edges are fixed when the system is built (one per
/// spring), so assembly writes into known slots and never searches or allocates.
#[derive(Clone, Debug, Default)]
pub struct BlockSparse {
    pub diag: Vec<Mat3>,
    pub edges: Vec<[u32; 2]>,
    /// Block (i, j) for edge [i, j].
    pub upper: Vec<Mat3>,
    /// Block (j, i) for edge [i, j].
    pub lower: Vec<Mat3>,
}

impl BlockSparse {
    pub fn new(n: usize, edges: &[[u32; 2]]) -> Self {
        BlockSparse {
            diag: vec![Mat3::zeros(); n],
            edges: edges.to_vec(),
            upper: vec![Mat3::zeros(); edges.len()],
            lower: vec![Mat3::zeros(); edges.len()],
        }
    }

    pub fn dim(&self) -> usize {
        self.diag.len()
    }

    pub fn clear(&mut self) {
        self.diag.fill(Mat3::zeros());
        self.upper.fill(Mat3::zeros());
        self.lower.fill(Mat3::zeros());
    }

    /// y = A x.
    pub fn mul(&self, x: &[Vec3], y: &mut [Vec3]) {
        for ((yi, d), xi) in y.iter_mut().zip(&self.diag).zip(x) {
            *yi = d * xi;
        }
        for ((&[i, j], u), l) in self.edges.iter().zip(&self.upper).zip(&self.lower) {
            let (i, j) = (i as usize, j as usize);
            y[i] += u * x[j];
            y[j] += l * x[i];
        }
    }

    /// True when every block pair satisfies A(i,j) = A(j,i)^T to within `tol` (relative).
    pub fn is_symmetric(&self, tol: f64) -> bool {
        let scale = self
            .diag
            .iter()
            .chain(&self.upper)
            .map(|b| b.abs().max())
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
        let close = |a: &Mat3, b: &Mat3| (a - b).abs().max() <= tol * scale;
        self.diag.iter().all(|d| close(d, &d.transpose()))
            && self
                .upper
                .iter()
                .zip(&self.lower)
                .all(|(u, l)| close(u, &l.transpose()))
    }

    /// The matrix as a dense row-major 3n x 3n array (for tests and small diagnostics).
    pub fn to_dense(&self) -> Vec<Vec<f64>> {
        let n = 3 * self.dim();
        let mut a = vec![vec![0.0; n]; n];
        let mut add = |bi: usize, bj: usize, b: &Mat3| {
            for r in 0..3 {
                for c in 0..3 {
                    a[3 * bi + r][3 * bj + c] += b[(r, c)];
                }
            }
        };
        for (i, d) in self.diag.iter().enumerate() {
            add(i, i, d);
        }
        for ((&[i, j], u), l) in self.edges.iter().zip(&self.upper).zip(&self.lower) {
            add(i as usize, j as usize, u);
            add(j as usize, i as usize, l);
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mul_matches_dense_product() {
        let mut a = BlockSparse::new(3, &[[0, 2], [1, 2]]);
        for (k, d) in a.diag.iter_mut().enumerate() {
            *d = Mat3::from_fn(|r, c| (k * 9 + r * 3 + c) as f64);
        }
        a.upper[0] = Mat3::from_fn(|r, c| (r + 2 * c) as f64 - 1.5);
        a.lower[0] = Mat3::from_fn(|r, c| (r * c) as f64 + 0.25);
        a.upper[1] = Mat3::identity() * 2.0;
        a.lower[1] = Mat3::from_fn(|r, c| (r as f64) - (c as f64));
        let x = [
            Vec3::new(1.0, -2.0, 0.5),
            Vec3::new(0.0, 3.0, 1.0),
            Vec3::new(-1.0, 1.0, 2.0),
        ];
        let mut y = [Vec3::zeros(); 3];
        a.mul(&x, &mut y);
        let dense = a.to_dense();
        let flat: Vec<f64> = x.iter().flat_map(|v| v.iter().copied()).collect();
        for r in 0..9 {
            let expect: f64 = (0..9).map(|c| dense[r][c] * flat[c]).sum();
            assert!((y[r / 3][r % 3] - expect).abs() < 1e-12);
        }
    }
}
