//! The normal equations of one image's quadratic terms, shared by the
//! least-squares solver (`unbounded`) and the ADMM U-step.
//!
//! For targets T_j and a weight κ > 0 the system minimises
//!
//! κ Σⱼ wⱼ ‖A_j(U) − T_j‖²_F + λ Σₖ ‖M U α_k + t − p_k‖² + (v · u_pin − d)²,
//!
//! i.e. H x = b with H = κ (Gᵀ W G) ⊗ I₃ + λ Σₖ (α_k α_kᵀ) ⊗ (MᵀM) + e e ⊗ v vᵀ
//! and x[3k + r] = U[k][r]. With κ = 1 and T = R it is the unbounded problem;
//! the ADMM U-step uses κ = 1 + ρ and T = (R + ρ B) / (1 + ρ). H depends on
//! the camera, λ and κ only, so it is factored once (sparse Cholesky with a
//! fill-reducing ordering, faer) and reused for every right-hand side.

use super::{ImageTerm, SolveError};
use crate::mesh::Vec3;
use crate::tet::deform::DeformationGradient;
use faer::prelude::Solve;
use faer::sparse::linalg::solvers::Llt;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use nalgebra::Matrix3;

/// Gᵀ W G as (row, col, value) entries of the n × n matrix (the tet mesh's
/// volume-weighted "cotangent" Laplacian), computed once per mesh.
#[derive(Debug, Clone)]
pub struct ArapLaplacian {
    entries: Vec<(usize, usize, f64)>,
}

impl ArapLaplacian {
    pub fn new(gradient: &DeformationGradient) -> ArapLaplacian {
        let mut entries = Vec::new();
        for (row, lane) in gradient.operator.row_iter().enumerate() {
            let w = gradient.weights[row / 3];
            let (cols, values) = (lane.col_indices(), lane.values());
            for (&a, &ga) in cols.iter().zip(values) {
                for (&b, &gb) in cols.iter().zip(values) {
                    entries.push((a, b, w * ga * gb));
                }
            }
        }
        ArapLaplacian { entries }
    }
}

/// One image's factored system H and the target-independent part of b.
pub struct ImageSystem {
    factor: Llt<usize, f64>,
    /// λ Σₖ α_k ⊗ Mᵀ(p_k − t) + e_pin ⊗ v d.
    base: Mat<f64>,
    kappa: f64,
}

impl ImageSystem {
    /// Assembles and factors H for `image` with ARAP weight `kappa`.
    pub fn new(
        laplacian: &ArapLaplacian,
        vertices: usize,
        image: &ImageTerm,
        lambda: f64,
        kappa: f64,
    ) -> Result<ImageSystem, SolveError> {
        let n = vertices;
        let mut h: Vec<Triplet<usize, usize, f64>> =
            Vec::with_capacity(3 * laplacian.entries.len());
        let mut base = Mat::<f64>::zeros(3 * n, 1);
        for &(a, c, value) in &laplacian.entries {
            for r in 0..3 {
                h.push(Triplet::new(3 * a + r, 3 * c + r, kappa * value));
            }
        }
        // Positions: λ (α αᵀ) ⊗ (MᵀM) and λ α ⊗ Mᵀ(p − t).
        let mtm = image.projection.transpose() * image.projection;
        for (row, target) in &image.clicks {
            let pull = image.projection.transpose() * (target - image.translation);
            for &(a, alpha_a) in row {
                let a = a as usize;
                for r in 0..3 {
                    base[(3 * a + r, 0)] += lambda * alpha_a * pull[r];
                }
                for &(c, alpha_c) in row {
                    let c = c as usize;
                    for r in 0..3 {
                        for s in 0..3 {
                            let value = lambda * alpha_a * alpha_c * mtm[(r, s)];
                            h.push(Triplet::new(3 * a + r, 3 * c + s, value));
                        }
                    }
                }
            }
        }
        // Pin the depth of one vertex along the viewing ray.
        let (pin, depth) = (image.pin.0 as usize, image.pin.1);
        for r in 0..3 {
            base[(3 * pin + r, 0)] += image.view[r] * depth;
            for s in 0..3 {
                h.push(Triplet::new(
                    3 * pin + r,
                    3 * pin + s,
                    image.view[r] * image.view[s],
                ));
            }
        }
        let matrix = SparseColMat::<usize, f64>::try_new_from_triplets(3 * n, 3 * n, &h)
            .map_err(|e| SolveError::Singular(format!("{e:?}")))?;
        let factor = matrix
            .sp_cholesky(Side::Lower)
            .map_err(|e| SolveError::Singular(format!("{e:?}")))?;
        Ok(ImageSystem {
            factor,
            base,
            kappa,
        })
    }

    /// The minimiser U for ARAP targets T_j (one per tet).
    pub fn solve(
        &self,
        gradient: &DeformationGradient,
        targets: &[Matrix3<f64>],
    ) -> Result<Vec<Vec3>, SolveError> {
        let mut b = self.base.clone();
        // κ Gᵀ W T: row (j, c) of G meets column c of T_j.
        for (row, lane) in gradient.operator.row_iter().enumerate() {
            let (j, c) = (row / 3, row % 3);
            let scale = self.kappa * gradient.weights[j];
            let column = targets[j].column(c) * scale;
            for (&k, &g) in lane.col_indices().iter().zip(lane.values()) {
                for r in 0..3 {
                    b[(3 * k + r, 0)] += g * column[r];
                }
            }
        }
        let x = self.factor.solve(&b);
        let u: Vec<Vec3> = (0..b.nrows() / 3)
            .map(|k| Vec3::new(x[(3 * k, 0)], x[(3 * k + 1, 0)], x[(3 * k + 2, 0)]))
            .collect();
        if u.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(SolveError::Singular("the solution is not finite".into()));
        }
        Ok(u)
    }
}
