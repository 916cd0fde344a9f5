//! The normal equations of one image's quadratic terms, shared by the
//! least-squares solver (`unbounded`) and the ADMM U-step.
//!
//! For targets T_j and a weight κ > 0 the system minimises
//!
//! κ Σⱼ wⱼ ‖A_j(U) − T_j‖²_F + λ Σₖ ω_k ‖M U α_k + t − p_k‖² + (v · u_pin − d)²,
//!
//! i.e. H x = b with H = κ L ⊗ I₃ + λ K ⊗ MᵀM + e eᵀ ⊗ v vᵀ, where
//! L = Gᵀ W G (the tet mesh's volume-weighted Laplacian) and K = Σₖ ω_k α_k α_kᵀ
//! (the clicks' MLS rows and weights). With κ = 1 and T = R it is the unbounded problem;
//! the ADMM U-step uses κ = 1 + ρ and T = (R + ρ B) / (1 + ρ).
//!
//! In the camera's frame E = [e₁ e₂ v] (the eigenvectors of MᵀM = μ₁e₁e₁ᵀ +
//! μ₂e₂e₂ᵀ; v, the viewing ray, is its null direction) every term is
//! diagonal, so H splits into three n × n systems, one per coordinate:
//! κL + λμ₁K, κL + λμ₂K and κL + e eᵀ. They share one sparsity pattern and
//! its symbolic Cholesky (fill-reducing ordering, faer); each is factored
//! once per camera and κ and reused for every right-hand side: three factors
//! of n × n matrices in place of one of the coupled 3n × 3n system.

use super::{ImageTerm, SolveError};
use crate::mat3::SymmetricEigen3;
use crate::mesh::Vec3;
use crate::tet::deform::DeformationGradient;
use crate::tet::embed::MlsRow;
use faer::prelude::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Pair, SparseColMatRef, SymbolicSparseColMat};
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

/// One image's three factored coordinate systems (module docs) and the
/// target-independent part of b.
#[derive(Debug, Clone)]
pub struct ImageSystem {
    /// The n × n pattern of L, K and the pin, and its symbolic Cholesky.
    pattern: SymbolicSparseColMat<usize>,
    symbolic: SymbolicLlt<usize>,
    /// L and K on the pattern, and the index of the pin's diagonal entry.
    laplacian: Vec<f64>,
    gram: Vec<f64>,
    pin_slot: usize,
    /// The clicks' MLS rows and the pinned vertex the pattern was built for.
    rows: Vec<MlsRow>,
    pin: usize,
    /// The clicks' weights ω_k that `gram` holds, and the slot of every
    /// α_ka α_kc of K in the order [`gram_values`] visits them.
    weights: Vec<f64>,
    gram_slots: Vec<usize>,
    camera: CameraFrame,
    /// The factors of κL + λμ₁K, κL + λμ₂K, κL + e eᵀ.
    factors: [Llt<usize, f64>; 3],
    kappa: f64,
}

fn singular(e: impl std::fmt::Debug) -> SolveError {
    SolveError::Singular(format!("{e:?}"))
}

/// The index of entry (row, col) in the values of `pattern` (rows sorted
/// within each column).
fn slot(
    pattern: &SymbolicSparseColMat<usize>,
    row: usize,
    col: usize,
) -> Result<usize, SolveError> {
    let range = pattern.col_range(col);
    pattern.row_idx()[range.clone()]
        .binary_search(&row)
        .map(|k| range.start + k)
        .map_err(|_| singular("an entry is missing from its own pattern"))
}

impl ImageSystem {
    /// Assembles and factors the systems for `image` with ARAP weight `kappa`.
    pub fn new(
        laplacian: &ArapLaplacian,
        vertices: usize,
        image: &ImageTerm,
        lambda: f64,
        kappa: f64,
    ) -> Result<ImageSystem, SolveError> {
        let n = vertices;
        let rows: Vec<MlsRow> = image.clicks.iter().map(|c| c.row.clone()).collect();
        let weights: Vec<f64> = image.clicks.iter().map(|c| c.weight).collect();
        let pin = image.pin.0 as usize;
        let gram_pairs = rows.iter().flat_map(|row| {
            row.iter()
                .flat_map(|&(a, _)| row.iter().map(move |&(c, _)| (a as usize, c as usize)))
        });
        let indices: Vec<Pair<usize, usize>> = laplacian
            .entries
            .iter()
            .map(|&(a, c, _)| (a, c))
            .chain(gram_pairs.clone())
            .chain([(pin, pin)])
            .map(|(a, c)| Pair::new(a, c))
            .collect();
        let (pattern, _) =
            SymbolicSparseColMat::try_new_from_indices(n, n, &indices).map_err(singular)?;
        let mut values = vec![0.0; pattern.row_idx().len()];
        for &(a, c, value) in &laplacian.entries {
            values[slot(&pattern, a, c)?] += value;
        }
        let laplacian = values;
        let gram_slots = gram_pairs
            .map(|(a, c)| slot(&pattern, a, c))
            .collect::<Result<Vec<_>, _>>()?;
        let gram = gram_values(&rows, &weights, &gram_slots, laplacian.len());
        let pin_slot = slot(&pattern, pin, pin)?;
        let symbolic = SymbolicLlt::try_new(pattern.as_ref(), Side::Lower).map_err(singular)?;
        let camera = CameraFrame::of(image, lambda, n)?;
        let factors = factorize(
            &pattern,
            &symbolic,
            (&laplacian, &gram, pin_slot),
            &camera,
            kappa,
        )?;
        Ok(ImageSystem {
            pattern,
            symbolic,
            laplacian,
            gram,
            pin_slot,
            rows,
            pin,
            weights,
            gram_slots,
            camera,
            factors,
            kappa,
        })
    }

    /// Refactors the systems for a new camera (or λ, κ, click weights) of
    /// the same mesh. The pattern and its symbolic factorisation are kept
    /// when the clicks' MLS rows and the pin are those it was built for;
    /// otherwise the system is built anew from `laplacian`, which is called
    /// only then.
    pub fn update(
        &mut self,
        laplacian: impl FnOnce() -> ArapLaplacian,
        image: &ImageTerm,
        lambda: f64,
        kappa: f64,
    ) -> Result<(), SolveError> {
        let same = image.pin.0 as usize == self.pin
            && image.clicks.len() == self.rows.len()
            && image
                .clicks
                .iter()
                .zip(&self.rows)
                .all(|(click, kept)| click.row == *kept);
        if !same {
            *self = ImageSystem::new(&laplacian(), self.camera.base.nrows(), image, lambda, kappa)?;
            return Ok(());
        }
        if image
            .clicks
            .iter()
            .zip(&self.weights)
            .any(|(click, &kept)| click.weight != kept)
        {
            self.weights = image.clicks.iter().map(|c| c.weight).collect();
            self.gram = gram_values(&self.rows, &self.weights, &self.gram_slots, self.gram.len());
        }
        self.camera = CameraFrame::of(image, lambda, self.camera.base.nrows())?;
        self.set_kappa(kappa)
    }

    /// Refactors the systems for a new ARAP weight `kappa` (same pattern).
    pub fn set_kappa(&mut self, kappa: f64) -> Result<(), SolveError> {
        self.factors = factorize(
            &self.pattern,
            &self.symbolic,
            (&self.laplacian, &self.gram, self.pin_slot),
            &self.camera,
            kappa,
        )?;
        self.kappa = kappa;
        Ok(())
    }

    /// The minimiser U for ARAP targets T_j (one per tet).
    pub fn solve(
        &self,
        gradient: &DeformationGradient,
        targets: &[Matrix3<f64>],
    ) -> Result<Vec<Vec3>, SolveError> {
        // κ Gᵀ W T: row (j, c) of G meets column c of T_j.
        let mut pull = vec![Vec3::zeros(); self.camera.base.nrows()];
        for (row, lane) in gradient.operator.row_iter().enumerate() {
            let (j, c) = (row / 3, row % 3);
            let column = targets[j].column(c) * (self.kappa * gradient.weights[j]);
            for (&k, &g) in lane.col_indices().iter().zip(lane.values()) {
                pull[k] += column * g;
            }
        }
        // into the frame, onto the camera's part
        let to_frame = self.camera.frame.transpose();
        let mut b = self.camera.base.clone();
        for (k, p) in pull.iter().enumerate() {
            let p = to_frame * p;
            for r in 0..3 {
                b[(k, r)] += p[r];
            }
        }
        for (axis, factor) in self.factors.iter().enumerate() {
            factor.solve_in_place(b.as_mut().col_mut(axis).as_mat_mut());
        }
        let u: Vec<Vec3> = (0..b.nrows())
            .map(|k| self.camera.frame * Vec3::new(b[(k, 0)], b[(k, 1)], b[(k, 2)]))
            .collect();
        if u.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(SolveError::Singular("the solution is not finite".into()));
        }
        Ok(u)
    }
}

/// K = Σₖ ω_k α_k α_kᵀ on a pattern of `len` values, `slots` the slot of
/// every α_ka α_kc in row-major order of each click's row.
fn gram_values(rows: &[MlsRow], weights: &[f64], slots: &[usize], len: usize) -> Vec<f64> {
    let mut values = vec![0.0; len];
    let products = rows.iter().zip(weights).flat_map(|(row, &w)| {
        row.iter()
            .flat_map(move |&(_, a)| row.iter().map(move |&(_, c)| w * (a * c)))
    });
    for (&slot, product) in slots.iter().zip(products) {
        values[slot] += product;
    }
    values
}

/// One camera in the terms of the coordinate systems.
#[derive(Debug, Clone)]
struct CameraFrame {
    /// [e₁ e₂ v] (columns), a rotation.
    frame: Matrix3<f64>,
    /// λμ₁, λμ₂: the positional weights along e₁, e₂.
    weights: [f64; 2],
    /// λ Σₖ ω_k α_k Eᵀ Mᵀ(p_k − t) + e_pin (0, 0, d): n × 3, in the frame.
    base: Mat<f64>,
}

impl CameraFrame {
    fn of(image: &ImageTerm, lambda: f64, n: usize) -> Result<CameraFrame, SolveError> {
        let mtm = image.projection.transpose() * image.projection;
        let eigen = SymmetricEigen3::new(&mtm);
        let mut frame = eigen.vectors;
        // the null direction of M is the viewing ray, up to its sign
        let along = frame.column(2).dot(&image.view);
        if along.abs() < 1.0 - 1e-9 {
            return Err(SolveError::Solver(
                "the viewing direction is not the camera's null direction".into(),
            ));
        }
        if along < 0.0 {
            frame.column_mut(2).neg_mut();
            frame.column_mut(1).neg_mut();
        }
        let mut base = Mat::zeros(n, 3);
        for click in &image.clicks {
            let pull = frame.transpose()
                * (image.projection.transpose() * (click.target - image.translation))
                * (lambda * click.weight);
            for &(a, alpha) in &click.row {
                for r in 0..2 {
                    base[(a as usize, r)] += alpha * pull[r];
                }
            }
        }
        base[(image.pin.0 as usize, 2)] += image.pin.1;
        Ok(CameraFrame {
            frame,
            weights: [lambda * eigen.values[0], lambda * eigen.values[1]],
            base,
        })
    }
}

/// The factors of κL + λμ₁K, κL + λμ₂K and κL + e eᵀ on `pattern`.
fn factorize(
    pattern: &SymbolicSparseColMat<usize>,
    symbolic: &SymbolicLlt<usize>,
    (laplacian, gram, pin_slot): (&[f64], &[f64], usize),
    camera: &CameraFrame,
    kappa: f64,
) -> Result<[Llt<usize, f64>; 3], SolveError> {
    let factor = |axis: usize| {
        let mut values: Vec<f64> = match axis {
            2 => laplacian.iter().map(|l| kappa * l).collect(),
            _ => (laplacian.iter().zip(gram))
                .map(|(l, k)| kappa * l + camera.weights[axis] * k)
                .collect(),
        };
        if axis == 2 {
            values[pin_slot] += 1.0;
        }
        let matrix = SparseColMatRef::new(pattern.as_ref(), &values);
        Llt::try_new_with_symbolic(symbolic.clone(), matrix, Side::Lower).map_err(singular)
    };
    Ok([factor(0)?, factor(1)?, factor(2)?])
}
