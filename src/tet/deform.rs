//! Deformation gradients A_j(U) = [u₁−u₄, u₂−u₄, u₃−u₄] D_j⁻¹ (eqcont0) as one
//! sparse linear operator, and the ARAP energy Σ_j w_j ‖A_j − R_j‖²_F (eqn:ARAP)
//! with normalised volume weights w_j = vol_j / Σ vol.

use super::TetMesh;
use crate::mat3::{is_positive_definite, norm_below, Svd3};
use crate::mesh::Vec3;
use nalgebra::Matrix3;
use nalgebra_sparse::{CooMatrix, CsrMatrix};
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum DeformError {
    #[error("tet {tet} is degenerate or inverted (signed volume {volume:e}): its rest shape D_j is not invertible")]
    DegenerateTet { tet: usize, volume: f64 },
}

/// The linear map U ↦ (A_j(U))_j for one tet mesh.
///
/// It acts on each coordinate separately: with U_r the n-vector of the r-th
/// coordinate of all deformed vertices, row r of A_j is `(G U_r)[3j..3j+3]`,
/// where G is the 3m × n matrix stored here.
#[derive(Debug, Clone)]
pub struct DeformationGradient {
    pub operator: CsrMatrix<f64>,
    /// w_j = vol_j / Σ vol.
    pub weights: Vec<f64>,
}

impl DeformationGradient {
    pub fn new(mesh: &TetMesh) -> Result<DeformationGradient, DeformError> {
        let m = mesh.tets.len();
        let mut coo = CooMatrix::new(3 * m, mesh.vertices.len());
        let mut volumes = Vec::with_capacity(m);
        for (j, tet) in mesh.tets.iter().enumerate() {
            let volume = mesh.volume(j);
            let inverse = mesh
                .edge_matrix(j)
                .try_inverse()
                .filter(|_| volume > 0.0)
                .ok_or(DeformError::DegenerateTet { tet: j, volume })?;
            // A_j = U_j E D⁻¹ with U_j = [u₁ u₂ u₃ u₄] and E = [I; −1 −1 −1].
            for c in 0..3 {
                let mut last = 0.0;
                for k in 0..3 {
                    let b = inverse[(k, c)];
                    coo.push(3 * j + c, tet[k] as usize, b);
                    last -= b;
                }
                coo.push(3 * j + c, tet[3] as usize, last);
            }
            volumes.push(volume);
        }
        let total: f64 = volumes.iter().sum();
        Ok(DeformationGradient {
            operator: CsrMatrix::from(&coo),
            weights: volumes.iter().map(|v| v / total).collect(),
        })
    }

    pub fn tets(&self) -> usize {
        self.weights.len()
    }

    /// All deformation gradients A_j for the deformed vertex positions `u`.
    pub fn apply(&self, u: &[Vec3]) -> Vec<Matrix3<f64>> {
        let mut a = vec![Matrix3::zeros(); self.tets()];
        for (row, lane) in self.operator.row_iter().enumerate() {
            let (j, c) = (row / 3, row % 3);
            let mut col = Vec3::zeros();
            for (&k, &value) in lane.col_indices().iter().zip(lane.values()) {
                col += u[k] * value;
            }
            a[j].set_column(c, &col);
        }
        a
    }

    /// ARAP energy Σ_j w_j ‖A_j(U) − R_j‖²_F for given rotations (eqn:ARAP).
    pub fn arap_energy(&self, u: &[Vec3], rotations: &[Matrix3<f64>]) -> f64 {
        self.apply(u)
            .iter()
            .zip(rotations)
            .zip(&self.weights)
            .map(|((a, r), w)| w * (a - r).norm_squared())
            .sum()
    }
}

/// Whether det A > 0 and [`distortion`]`(A) < c`, without a decomposition:
/// σmax < c ⟺ c²I − AᵀA ≻ 0 and σmin > 1/c ⟺ AᵀA − I/c² ≻ 0 (Sylvester).
pub fn within_bound(a: &Matrix3<f64>, c: f64) -> bool {
    a.determinant() > 0.0
        && norm_below(a, c)
        && is_positive_definite(&(a.transpose() * a - Matrix3::identity() / (c * c)))
}

/// max(σmax(A), 1/σmin(A)): how far A is from a rotation in the paper's
/// bound max(‖A‖₂, ‖A⁻¹‖₂) ≤ c (∞ for a singular A; a reflection is not
/// told apart, check det A for flips).
pub fn distortion(a: &Matrix3<f64>) -> f64 {
    let s = Svd3::new(a).sigma;
    if s.z > 0.0 {
        s.x.max(1.0 / s.z)
    } else {
        f64::INFINITY
    }
}

/// The rotation closest to `a` in the Frobenius norm: U Vᵀ of the signed
/// SVD, whose U and V are rotations, so the result is proper even when
/// det a ≤ 0.
pub fn closest_rotation(a: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = Svd3::signed(a);
    svd.u * svd.v.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tet::tests::cube;
    use nalgebra::Rotation3;

    #[test]
    fn rigid_motion_gives_rotations_and_zero_arap_energy() {
        let mesh = cube();
        let op = DeformationGradient::new(&mesh).unwrap();
        let r = *Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
        let t = Vec3::new(4.0, -2.0, 0.5);
        let u: Vec<Vec3> = mesh.vertices.iter().map(|v| r * v + t).collect();
        let a = op.apply(&u);
        assert!(a.iter().all(|a| (a - r).norm() < 1e-12));
        let rotations: Vec<_> = a.iter().map(closest_rotation).collect();
        assert!(rotations.iter().all(|q| (q - r).norm() < 1e-12));
        assert!(op.arap_energy(&u, &rotations) < 1e-24);
    }

    #[test]
    fn uniform_scale_gives_scaled_identity_and_known_energy() {
        let mesh = cube();
        let op = DeformationGradient::new(&mesh).unwrap();
        let k = 1.7;
        let u: Vec<Vec3> = mesh.vertices.iter().map(|v| v * k).collect();
        let a = op.apply(&u);
        assert!(a
            .iter()
            .all(|a| (a - Matrix3::identity() * k).norm() < 1e-12));
        let identity = vec![Matrix3::identity(); op.tets()];
        // Σ w_j ‖(k−1) I‖² = 3 (k−1)² since the weights sum to 1.
        assert!((op.arap_energy(&u, &identity) - 3.0 * (k - 1.0f64).powi(2)).abs() < 1e-12);
    }

    #[test]
    fn within_bound_agrees_with_the_distortion() {
        let r = *Rotation3::from_euler_angles(0.7, 0.2, -1.3).matrix();
        let q = *Rotation3::from_euler_angles(-0.4, 1.1, 0.3).matrix();
        for sigma in [
            [1.0, 1.0, 1.0],
            [1.2, 1.0, 0.9],
            [1.05, 1.05, 1.0 / 1.05],
            [2.0, 0.5, 0.5],
            [1.1, 1.0, -1.0],
            [1.0, 1.0, 0.0],
        ] {
            let a = r * Matrix3::from_diagonal(&Vec3::from(sigma)) * q;
            let d = if a.determinant() > 0.0 {
                distortion(&a)
            } else {
                f64::INFINITY
            };
            for c in [1.01, 1.1, 1.2 + 1e-9, 1.3, 2.5] {
                // the test must not decide on rounding where d = c exactly
                if (d - c).abs() > 1e-9 {
                    assert_eq!(within_bound(&a, c), d < c, "σ {sigma:?}, c {c}");
                }
            }
        }
    }

    #[test]
    fn closest_rotation_is_proper_for_a_reflection() {
        let reflect = Matrix3::from_diagonal(&Vec3::new(1.0, 2.0, -0.5));
        let r = closest_rotation(&reflect);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-12);
    }

    #[test]
    fn flat_tet_is_an_error_naming_it() {
        let mut mesh = cube();
        mesh.vertices[7] = Vec3::new(1.0, 1.0, 0.0);
        mesh.vertices[6] = Vec3::new(0.0, 1.0, 0.0);
        mesh.vertices[5] = Vec3::new(1.0, 0.0, 0.0);
        mesh.vertices[4] = Vec3::new(0.0, 0.0, 0.0);
        assert!(matches!(
            DeformationGradient::new(&mesh),
            Err(DeformError::DegenerateTet { .. })
        ));
    }
}
