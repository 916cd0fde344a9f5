//! The normal equations of one image's quadratic terms, shared by the
//! least-squares solver (`unbounded`) and the ADMM U-step.
//!
//! For targets T_j and a weight κ > 0 the system minimises
//!
//! κ Σⱼ wⱼ ‖A_j(U) − T_j‖²_F + λ Σₖ ‖M U α_k + t − p_k‖² + (v · u_pin − d)²,
//!
//! i.e. H x = b with H = κ (Gᵀ W G) ⊗ I₃ + λ Σₖ (α_k α_kᵀ) ⊗ (MᵀM) + e e ⊗ v vᵀ
//! and `x[3k + r] = U[k][r]`. With κ = 1 and T = R it is the unbounded problem;
//! the ADMM U-step uses κ = 1 + ρ and T = (R + ρ B) / (1 + ρ). H depends on
//! the camera, λ and κ only, so it is factored once (sparse Cholesky with a
//! fill-reducing ordering, faer) and reused for every right-hand side.

use super::{ImageTerm, SolveError};
use crate::mesh::Vec3;
use crate::tet::deform::DeformationGradient;
use faer::prelude::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Argsort, Pair, SparseColMat, SparseColMatRef, SymbolicSparseColMat};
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
///
/// H = κ L + C keeps its two parts on one sparsity pattern with its
/// symbolic Cholesky: a new κ (ADMM's ρ) costs one numeric factorisation,
/// and so does a new camera for the same clicked vertices ([`Self::update`]).
#[derive(Debug, Clone)]
pub struct ImageSystem {
    /// The (row, col) of every assembled entry, in assembly order.
    indices: Vec<Pair<usize, usize>>,
    pattern: SymbolicSparseColMat<usize>,
    order: Argsort<usize>,
    symbolic: SymbolicLlt<usize>,
    /// (Gᵀ W G) ⊗ I₃ on the pattern.
    arap: Vec<f64>,
    /// The positional and pin terms on the pattern.
    rest: Vec<f64>,
    factor: Llt<usize, f64>,
    /// λ Σₖ α_k ⊗ Mᵀ(p_k − t) + e_pin ⊗ v d.
    base: Mat<f64>,
    kappa: f64,
}

/// H's entries in assembly order, split into the ARAP and the other terms,
/// and the target-independent right-hand side.
struct Assembly {
    indices: Vec<Pair<usize, usize>>,
    arap: Vec<f64>,
    rest: Vec<f64>,
    base: Mat<f64>,
}

fn assemble(laplacian: &ArapLaplacian, n: usize, image: &ImageTerm, lambda: f64) -> Assembly {
    let capacity = 3 * laplacian.entries.len();
    let mut indices = Vec::with_capacity(capacity);
    let (mut arap, mut rest) = (Vec::with_capacity(capacity), Vec::with_capacity(capacity));
    let mut push = |row: usize, col: usize, a: f64, r: f64| {
        indices.push(Pair::new(row, col));
        arap.push(a);
        rest.push(r);
    };
    for &(a, c, value) in &laplacian.entries {
        for r in 0..3 {
            push(3 * a + r, 3 * c + r, value, 0.0);
        }
    }
    // Positions: λ (α αᵀ) ⊗ (MᵀM) and λ α ⊗ Mᵀ(p − t).
    let mtm = image.projection.transpose() * image.projection;
    let mut base = Mat::<f64>::zeros(3 * n, 1);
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
                        push(
                            3 * a + r,
                            3 * c + s,
                            0.0,
                            lambda * alpha_a * alpha_c * mtm[(r, s)],
                        );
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
            push(3 * pin + r, 3 * pin + s, 0.0, image.view[r] * image.view[s]);
        }
    }
    Assembly {
        indices,
        arap,
        rest,
        base,
    }
}

fn singular(e: impl std::fmt::Debug) -> SolveError {
    SolveError::Singular(format!("{e:?}"))
}

/// `values` (in assembly order) summed onto the pattern.
fn on_pattern(
    pattern: &SymbolicSparseColMat<usize>,
    order: &Argsort<usize>,
    values: &[f64],
) -> Result<Vec<f64>, SolveError> {
    SparseColMat::new_from_argsort(pattern.clone(), order, values)
        .map(|m| m.val().to_vec())
        .map_err(singular)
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
        let assembly = assemble(laplacian, n, image, lambda);
        let (pattern, order) =
            SymbolicSparseColMat::try_new_from_indices(3 * n, 3 * n, &assembly.indices)
                .map_err(singular)?;
        let arap = on_pattern(&pattern, &order, &assembly.arap)?;
        let rest = on_pattern(&pattern, &order, &assembly.rest)?;
        let symbolic = SymbolicLlt::try_new(pattern.as_ref(), Side::Lower).map_err(singular)?;
        let factor = factorize(&pattern, &symbolic, &arap, &rest, kappa)?;
        Ok(ImageSystem {
            indices: assembly.indices,
            pattern,
            order,
            symbolic,
            arap,
            rest,
            factor,
            base: assembly.base,
            kappa,
        })
    }

    /// Re-assembles and refactors H for a new camera (or λ, κ) of the same
    /// mesh, keeping the symbolic factorisation when the clicked vertices and
    /// the pin are those it was built for.
    pub fn update(
        &mut self,
        laplacian: &ArapLaplacian,
        image: &ImageTerm,
        lambda: f64,
        kappa: f64,
    ) -> Result<(), SolveError> {
        let n = self.base.nrows() / 3;
        let assembly = assemble(laplacian, n, image, lambda);
        if assembly.indices != self.indices {
            *self = ImageSystem::new(laplacian, n, image, lambda, kappa)?;
            return Ok(());
        }
        self.arap = on_pattern(&self.pattern, &self.order, &assembly.arap)?;
        self.rest = on_pattern(&self.pattern, &self.order, &assembly.rest)?;
        self.base = assembly.base;
        self.set_kappa(kappa)
    }

    /// Refactors H for a new ARAP weight `kappa` (same pattern).
    pub fn set_kappa(&mut self, kappa: f64) -> Result<(), SolveError> {
        self.factor = factorize(&self.pattern, &self.symbolic, &self.arap, &self.rest, kappa)?;
        self.kappa = kappa;
        Ok(())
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

/// The numeric Cholesky factor of κ `arap` + `rest` on `pattern`.
fn factorize(
    pattern: &SymbolicSparseColMat<usize>,
    symbolic: &SymbolicLlt<usize>,
    arap: &[f64],
    rest: &[f64],
    kappa: f64,
) -> Result<Llt<usize, f64>, SolveError> {
    let values: Vec<f64> = arap.iter().zip(rest).map(|(a, r)| kappa * a + r).collect();
    let matrix = SparseColMatRef::new(pattern.as_ref(), &values);
    Llt::try_new_with_symbolic(symbolic.clone(), matrix, Side::Lower).map_err(singular)
}
