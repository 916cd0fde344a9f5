//! The exact convex solver (DESIGN.md §3.6 `sdp`): the problem of
//! [`super`] (§4 "Realizing the optimization", eqn:opt_convex) as one
//! Clarabel conic program over all images,
//!
//! minimise ½ xᵀPx + qᵀx subject to b − Ax ∈ K.
//!
//! Variables x: per image i the block [U_i (3n, vertex k's coordinate r at
//! 3k + r), Γ_i (m), γ_i (m)], then s (m) for `Bounds::Learned`.
//!
//! Cones K, in this order: one nonnegative cone for c_j − Γ_ij (all i, j) and
//! s_j ≥ 0, then for every (i, j) the 6×6 LMI [[Γ I, A], [Aᵀ, Γ I]] ⪰ 0
//! (σmax(A_ij) ≤ Γ_ij), the 3×3 LMI sym(R_ijᵀ A_ij) − γ_ij I ⪰ 0
//! (σmin(A_ij) ≥ γ_ij, with ⪰ as in Lipman 2012 rather than the paper's ⪯) and
//! the second-order cone ‖(2, γ_ij − c_j)‖ ≤ γ_ij + c_j (γ_ij c_j ≥ 1).
//!
//! A d×d LMI is Clarabel's `PSDTriangleConeT(d)`: the upper triangle by
//! columns, (0,0), (0,1), (1,1), (0,2), …, with the off-diagonal entries
//! scaled by √2 (clarabel's `svec`), so that the vector's inner product is the
//! matrix's.
//!
//! The cones are tiny, so OpenBLAS threads only cost: run with
//! `OPENBLAS_NUM_THREADS=1`.

use super::{Bounds, ConvexProblem, ConvexSolution, ConvexSolver, SolveError};
use crate::mesh::Vec3;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::Matrix3;
use std::f64::consts::SQRT_2;
use std::time::Instant;

// Links the system OpenBLAS that clarabel's LAPACK calls resolve to.
extern crate openblas_src;

/// The `sdp` solver: Clarabel on the whole problem of all images at once.
///
/// Clarabel is an interior-point method, so `start` is not used. Between
/// calls whose problems have the same sparsity (same mesh, images, clicks,
/// pins and kind of bounds: the outer iterations of one job) the Clarabel
/// solver is kept and only its data is replaced (`update_P/q/A/b`), which
/// skips the setup (KKT ordering and symbolic factorisation, about 5% of a
/// solve at 1,500 tets); Clarabel then keeps the equilibration of the first
/// problem, which only affects its conditioning.
///
/// `solved` is true for Clarabel's `Solved` and `AlmostSolved`. A finite
/// last iterate after `MaxIterations`, `MaxTime`, `InsufficientProgress` or
/// `NumericalError` is returned with `solved: false`; infeasibility
/// certificates and failed setups are [`SolveError::Solver`].
pub struct ClarabelSolver {
    settings: DefaultSettings<f64>,
    /// The caller's accuracy ([`ConvexSolver::relax_to`]).
    relaxed: Option<f64>,
    cache: Option<Cache>,
    objective: Option<f64>,
}

/// A set-up Clarabel solver and the structure it was set up for.
struct Cache {
    solver: DefaultSolver<f64>,
    p_pattern: Pattern,
    a_pattern: Pattern,
    cones: Vec<SupportedConeT<f64>>,
}

/// The dimensions and nonzero positions (colptr, rowval) of a CSC matrix.
type Pattern = (usize, usize, Vec<usize>, Vec<usize>);

fn pattern(matrix: &CscMatrix<f64>) -> Pattern {
    (
        matrix.m,
        matrix.n,
        matrix.colptr.clone(),
        matrix.rowval.clone(),
    )
}

impl ClarabelSolver {
    /// Clarabel's defaults except: quiet; the faer sparse LDL (several times
    /// faster than qdldl on the joint problem); presolve and chordal
    /// decomposition off (the cones are already small, and both forbid the
    /// data updates between calls); and gap and feasibility tolerances of
    /// 1e-9 instead of 1e-8, since this is the reference solver: with 1e-8
    /// the vertices are only good to ~1e-5 where f ≈ 0 (about 1e-7 with 1e-9,
    /// for one or two more iterations).
    pub fn new() -> ClarabelSolver {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .chordal_decomposition_enable(false)
            .direct_solve_method("faer".to_string())
            .tol_gap_abs(1e-9)
            .tol_gap_rel(1e-9)
            .tol_feas(1e-9)
            .build()
            .expect("valid Clarabel settings");
        ClarabelSolver::with_settings(settings)
    }

    /// A solver with the caller's Clarabel settings (e.g. tolerances,
    /// `max_iter`, `time_limit`). With presolve or chordal decomposition on,
    /// every call sets Clarabel up anew.
    pub fn with_settings(settings: DefaultSettings<f64>) -> ClarabelSolver {
        ClarabelSolver {
            settings,
            relaxed: None,
            cache: None,
            objective: None,
        }
    }

    /// The settings of the next solve: for a relaxed accuracy a and the
    /// last solve's objective f, gap and feasibility tolerances of a²·min(1, |f|),
    /// never tighter than the solver's own. The objective is quadratic in U,
    /// so a gap of a²|f| leaves U good to about a; Clarabel's relative gap is
    /// relative to max(1, |f|), hence the min for the small f of fits near
    /// the truth (a fixed a² let a rigid truth end 0.2% distorted). The
    /// first solve, with no f yet, is not relaxed.
    fn effective_settings(&self) -> DefaultSettings<f64> {
        let mut settings = self.settings.clone();
        if let (Some(a), Some(f)) = (self.relaxed, self.objective) {
            let tolerance = a * a * f.abs().min(1.0);
            settings.tol_gap_abs = settings.tol_gap_abs.max(tolerance);
            settings.tol_gap_rel = settings.tol_gap_rel.max(tolerance);
            settings.tol_feas = settings.tol_feas.max(tolerance);
        }
        settings
    }

    /// f at the last solution as Clarabel reports it: ½ xᵀPx + qᵀx plus the
    /// constant dropped from the objective. It includes the pin term, which is
    /// zero at a minimiser, so it matches [`ConvexProblem::energy`]'s `total`.
    pub fn objective(&self) -> Option<f64> {
        self.objective
    }

    /// The Clarabel solver for `program`: the cached one with its data
    /// and settings replaced when the structure matches, otherwise a new one.
    fn prepare(
        &mut self,
        program: Program,
        settings: DefaultSettings<f64>,
    ) -> Result<&mut DefaultSolver<f64>, SolveError> {
        let reusable = self.cache.as_ref().is_some_and(|cache| {
            cache.solver.is_data_update_allowed()
                && cache.p_pattern == pattern(&program.p)
                && cache.a_pattern == pattern(&program.a)
                && cache.cones == program.cones
        });
        if reusable {
            let solver = &mut self.cache.as_mut().expect("checked above").solver;
            solver
                .update_data(&program.p, &program.q, &program.a, &program.b)
                .map_err(|e| SolveError::Solver(format!("Clarabel data update: {e}")))?;
            solver
                .update_settings(settings)
                .map_err(|e| SolveError::Solver(format!("Clarabel settings update: {e:?}")))?;
        } else {
            self.cache = None;
            let solver = DefaultSolver::new(
                &program.p,
                &program.q,
                &program.a,
                &program.b,
                &program.cones,
                settings,
            )
            .map_err(|e| SolveError::Solver(format!("Clarabel setup: {e}")))?;
            self.cache = Some(Cache {
                p_pattern: pattern(&program.p),
                a_pattern: pattern(&program.a),
                cones: program.cones,
                solver,
            });
        }
        Ok(&mut self.cache.as_mut().expect("set above").solver)
    }
}

impl Default for ClarabelSolver {
    fn default() -> Self {
        ClarabelSolver::new()
    }
}

impl ConvexSolver for ClarabelSolver {
    fn solve(
        &mut self,
        problem: &ConvexProblem,
        _start: &[Vec<Vec3>],
    ) -> Result<ConvexSolution, SolveError> {
        let clock = Instant::now();
        let settings = self.effective_settings();
        self.objective = None;
        let program = Program::new(problem)?;
        let (layout, constant) = (program.layout, program.constant);
        let solver = self.prepare(program, settings)?;
        solver.solve();
        let solution = &solver.solution;
        let status = solution.status;
        let solved = matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved);
        let point = matches!(
            status,
            SolverStatus::Solved
                | SolverStatus::AlmostSolved
                | SolverStatus::MaxIterations
                | SolverStatus::MaxTime
                | SolverStatus::InsufficientProgress
                | SolverStatus::NumericalError
        );
        if !point || !solution.x.iter().all(|x| x.is_finite()) {
            return Err(SolveError::Solver(format!(
                "Clarabel returned no point: {status:?}"
            )));
        }
        let x = &solution.x;
        let vertices = (0..layout.images)
            .map(|i| {
                (0..layout.vertices)
                    .map(|k| Vec3::from_fn(|r, _| x[layout.u(i, k, r)]))
                    .collect()
            })
            .collect();
        let bounds = match &problem.bounds {
            Bounds::Fixed(c) => c.clone(),
            Bounds::Learned { eps, .. } => (0..layout.tets)
                .map(|j| 1.0 + eps + x[layout.s(j)])
                .collect(),
            Bounds::None => unreachable!("rejected by Program::new"),
        };
        let objective = solution.obj_val + constant;
        let iterations = solution.iterations as usize;
        self.objective = Some(objective);
        Ok(ConvexSolution {
            vertices,
            bounds: Some(bounds),
            status: format!("{status:?}"),
            solved,
            iterations,
            seconds: clock.elapsed().as_secs_f64(),
        })
    }

    fn relax_to(&mut self, accuracy: f64) {
        self.relaxed = Some(accuracy);
    }
}

/// Where each variable sits in x.
#[derive(Debug, Clone, Copy)]
struct Layout {
    images: usize,
    vertices: usize,
    tets: usize,
    learned: bool,
}

impl Layout {
    fn block(&self) -> usize {
        3 * self.vertices + 2 * self.tets
    }
    /// Coordinate r of vertex k of U_i.
    fn u(&self, i: usize, k: usize, r: usize) -> usize {
        i * self.block() + 3 * k + r
    }
    /// Γ_ij, the bound on σmax(A_ij).
    fn upper(&self, i: usize, j: usize) -> usize {
        i * self.block() + 3 * self.vertices + j
    }
    /// γ_ij, the bound on σmin(A_ij).
    fn lower(&self, i: usize, j: usize) -> usize {
        i * self.block() + 3 * self.vertices + self.tets + j
    }
    /// s_j (`Bounds::Learned` only).
    fn s(&self, j: usize) -> usize {
        self.images * self.block() + j
    }
    fn columns(&self) -> usize {
        self.images * self.block() + if self.learned { self.tets } else { 0 }
    }
}

/// An affine expression constant + Σ coefficient · x[column].
#[derive(Debug, Clone, Default)]
struct Affine {
    constant: f64,
    terms: Vec<(usize, f64)>,
}

impl Affine {
    fn constant(constant: f64) -> Affine {
        Affine {
            constant,
            terms: Vec::new(),
        }
    }
    fn with(mut self, column: usize, coefficient: f64) -> Affine {
        self.terms.push((column, coefficient));
        self
    }
    fn scaled(mut self, factor: f64) -> Affine {
        self.constant *= factor;
        self.terms.iter_mut().for_each(|(_, a)| *a *= factor);
        self
    }
}

/// ½ xᵀPx + qᵀx + constant as a sum of weighted squares of affine terms.
#[derive(Debug, Default)]
struct Objective {
    /// Triplets of the upper triangle of P (repeats are summed).
    rows: Vec<usize>,
    cols: Vec<usize>,
    values: Vec<f64>,
    q: Vec<f64>,
    constant: f64,
}

impl Objective {
    fn new(columns: usize) -> Objective {
        Objective {
            q: vec![0.0; columns],
            ..Objective::default()
        }
    }

    /// Adds weight · e(x)²: P += 2w ℓℓᵀ, q += 2w d ℓ, constant += w d².
    /// Every ordered pair of terms with column(a) ≤ column(b) goes to the
    /// upper triangle, which also counts repeated columns right.
    fn add_square(&mut self, weight: f64, e: &Affine) {
        for &(a, la) in &e.terms {
            for &(b, lb) in &e.terms {
                if a <= b {
                    self.rows.push(a);
                    self.cols.push(b);
                    self.values.push(2.0 * weight * la * lb);
                }
            }
            self.q[a] += 2.0 * weight * e.constant * la;
        }
        self.constant += weight * e.constant * e.constant;
    }
}

/// Rows of b − Ax ∈ K, each given by its slack, an affine expression.
#[derive(Debug, Default)]
struct Constraints {
    rows: Vec<usize>,
    cols: Vec<usize>,
    values: Vec<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl Constraints {
    /// Appends the row whose slack b − a·x is `slack`.
    fn push_row(&mut self, slack: Affine) {
        let row = self.b.len();
        for (column, coefficient) in slack.terms {
            self.rows.push(row);
            self.cols.push(column);
            self.values.push(-coefficient);
        }
        self.b.push(slack.constant);
    }

    /// Appends S(x) ⪰ 0 for the symmetric d×d S whose upper-triangle entries
    /// `entry(row, col)` gives, in Clarabel's `svec` order.
    fn push_psd(&mut self, d: usize, mut entry: impl FnMut(usize, usize) -> Affine) {
        for col in 0..d {
            for row in 0..=col {
                let scale = if row == col { 1.0 } else { SQRT_2 };
                self.push_row(entry(row, col).scaled(scale));
            }
        }
        self.cones.push(SupportedConeT::PSDTriangleConeT(d));
    }

    /// Appends ‖(x₁, x₂)‖ ≤ t for [t, x₁, x₂].
    fn push_soc(&mut self, entries: [Affine; 3]) {
        entries.into_iter().for_each(|e| self.push_row(e));
        self.cones.push(SupportedConeT::SecondOrderConeT(3));
    }

    /// A (with `columns` columns), b and the cones.
    fn into_parts(self, columns: usize) -> (CscMatrix<f64>, Vec<f64>, Vec<SupportedConeT<f64>>) {
        let a =
            CscMatrix::new_from_triplets(self.b.len(), columns, self.rows, self.cols, self.values);
        (a, self.b, self.cones)
    }
}

/// The cones of one (image, tet) pair: with A = `a(r, c)`, R = `rotation`,
/// Γ and γ the columns `upper` and `lower`, and c = `bound`,
/// [[Γ I, A], [Aᵀ, Γ I]] ⪰ 0 (σmax(A) ≤ Γ), sym(Rᵀ A) − γ I ⪰ 0 (σmin(A) ≥ γ)
/// and ‖(2, γ − c)‖ ≤ γ + c (γ c ≥ 1). Γ ≤ c is a row of the nonnegative cone.
fn push_distortion_bounds(
    constraints: &mut Constraints,
    a: impl Fn(usize, usize) -> Affine,
    rotation: &Matrix3<f64>,
    (upper, lower): (usize, usize),
    bound: Affine,
) {
    constraints.push_psd(6, |row, col| match (row, col) {
        _ if row == col => Affine::default().with(upper, 1.0),
        (0..3, 3..6) => a(row, col - 3),
        _ => Affine::default(),
    });
    // sym(Rᵀ A)[p][q] = ½ Σ_r (R[r][p] A[r][q] + R[r][q] A[r][p])
    constraints.push_psd(3, |p, q| {
        let mut e = Affine::default();
        for r in 0..3 {
            let pq = a(r, q).scaled(0.5 * rotation[(r, p)]);
            let qp = a(r, p).scaled(0.5 * rotation[(r, q)]);
            e.constant += pq.constant + qp.constant;
            e.terms.extend(pq.terms.into_iter().chain(qp.terms));
        }
        if p == q {
            e.terms.push((lower, -1.0));
        }
        e
    });
    constraints.push_soc([
        bound.clone().with(lower, 1.0),
        Affine::constant(2.0),
        bound.scaled(-1.0).with(lower, 1.0),
    ]);
}

/// The Clarabel data of one problem.
struct Program {
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
    /// f − (½ xᵀPx + qᵀx).
    constant: f64,
    layout: Layout,
}

impl Program {
    fn new(problem: &ConvexProblem) -> Result<Program, SolveError> {
        let gradient = problem.gradient;
        let (n, m) = (gradient.operator.ncols(), gradient.tets());
        problem.check_bounded()?;
        let learned = matches!(problem.bounds, Bounds::Learned { .. });
        let layout = Layout {
            images: problem.images.len(),
            vertices: n,
            tets: m,
            learned,
        };
        // The (vertex k, G entry g) pairs of row 3j + c of G:
        // A_j[r][c] = Σ g U[k][r].
        let lane = |j: usize, c: usize| {
            let row = gradient.operator.row(3 * j + c);
            row.col_indices()
                .iter()
                .copied()
                .zip(row.values().iter().copied())
                .collect::<Vec<_>>()
        };
        let lanes: Vec<[Vec<(usize, f64)>; 3]> = (0..m)
            .map(|j| [lane(j, 0), lane(j, 1), lane(j, 2)])
            .collect();
        // A_ij[r][c] as an affine expression of U_i.
        let entry = |i: usize, j: usize, r: usize, c: usize| Affine {
            constant: 0.0,
            terms: lanes[j][c]
                .iter()
                .map(|&(k, g)| (layout.u(i, k, r), g))
                .collect(),
        };

        let mut objective = Objective::new(layout.columns());
        let share = 1.0 / layout.images as f64;
        for (i, image) in problem.images.iter().enumerate() {
            // (1/N) Σⱼ wⱼ ‖A_ij − R_ij‖²_F (eqn:ARAP)
            for (j, (w, rotation)) in gradient.weights.iter().zip(&image.rotations).enumerate() {
                for r in 0..3 {
                    for c in 0..3 {
                        let mut e = entry(i, j, r, c);
                        e.constant = -rotation[(r, c)];
                        objective.add_square(share * w, &e);
                    }
                }
            }
            // (λ/N) Σₖ ‖Mᵢ U_i α_ik + tᵢ − p_ik‖²
            for (mls, target) in &image.clicks {
                for axis in 0..2 {
                    let mut e = Affine::constant(image.translation[axis] - target[axis]);
                    for &(k, alpha) in mls {
                        for r in 0..3 {
                            e = e.with(
                                layout.u(i, k as usize, r),
                                alpha * image.projection[(axis, r)],
                            );
                        }
                    }
                    objective.add_square(share * problem.lambda, &e);
                }
            }
            // (1/N) (vᵢ · u_{i,pin} − dᵢ)²
            let (pin, depth) = image.pin;
            let e = (0..3).fold(Affine::constant(-depth), |e, r| {
                e.with(layout.u(i, pin as usize, r), image.view[r])
            });
            objective.add_square(share, &e);
        }

        // c_j as an affine expression.
        let bound = |j: usize| match &problem.bounds {
            Bounds::Fixed(c) => Affine::constant(c[j]),
            Bounds::Learned { eps, .. } => Affine::constant(1.0 + eps).with(layout.s(j), 1.0),
            Bounds::None => unreachable!("rejected above"),
        };
        let mut constraints = Constraints::default();
        for i in 0..layout.images {
            for j in 0..m {
                let mut e = bound(j);
                e.terms.push((layout.upper(i, j), -1.0));
                constraints.push_row(e);
            }
        }
        if let Bounds::Learned { eta, .. } = problem.bounds {
            for j in 0..m {
                constraints.push_row(Affine::default().with(layout.s(j), 1.0));
                objective.q[layout.s(j)] += eta;
            }
        }
        constraints
            .cones
            .push(SupportedConeT::NonnegativeConeT(constraints.b.len()));
        for (i, image) in problem.images.iter().enumerate() {
            for (j, rotation) in image.rotations.iter().enumerate() {
                push_distortion_bounds(
                    &mut constraints,
                    |r, c| entry(i, j, r, c),
                    rotation,
                    (layout.upper(i, j), layout.lower(i, j)),
                    bound(j),
                );
            }
        }

        let columns = layout.columns();
        let (a, b, cones) = constraints.into_parts(columns);
        Ok(Program {
            p: CscMatrix::new_from_triplets(
                columns,
                columns,
                objective.rows,
                objective.cols,
                objective.values,
            ),
            q: objective.q,
            a,
            b,
            cones,
            constant: objective.constant,
            layout,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    /// Clarabel's status and x for min qᵀx subject to `constraints`.
    fn solve_linear(q: Vec<f64>, constraints: Constraints) -> (SolverStatus, Vec<f64>) {
        let n = q.len();
        let (a, b, cones) = constraints.into_parts(n);
        let p = CscMatrix::zeros((n, n));
        let settings = ClarabelSolver::new().settings;
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).unwrap();
        solver.solve();
        (solver.solution.status, solver.solution.x.clone())
    }

    /// Whether the constant matrix `m` lies in the PSD cone as `push_psd` writes it.
    fn psd_status(m: Matrix3<f64>) -> SolverStatus {
        let mut constraints = Constraints::default();
        constraints.push_psd(3, |row, col| Affine::constant(m[(row, col)]));
        solve_linear(vec![0.0], constraints).0
    }

    #[test]
    fn psd_cone_is_the_upper_triangle_by_columns_with_sqrt2_off_diagonals() {
        // PSD (det of the lower block 0.56); it would not be with the
        // off-diagonal unscaled (1.2√2) or read as the lower triangle (a zero
        // on the diagonal next to an off-diagonal entry).
        let feasible = Matrix3::new(4.0, 0.0, 0.0, 0.0, 1.0, 1.2, 0.0, 1.2, 2.0);
        assert_eq!(psd_status(feasible), SolverStatus::Solved);
        let indefinite = Matrix3::new(4.0, 0.0, 0.0, 0.0, 1.0, 1.5, 0.0, 1.5, 2.0);
        assert_eq!(psd_status(indefinite), SolverStatus::PrimalInfeasible);
    }

    /// min Γ − γ over (Γ, γ) for a fixed A, R and bound c.
    fn extreme_bounds(a: Matrix3<f64>, rotation: Matrix3<f64>, c: f64) -> (SolverStatus, Vec<f64>) {
        let mut constraints = Constraints::default();
        push_distortion_bounds(
            &mut constraints,
            |r, col| Affine::constant(a[(r, col)]),
            &rotation,
            (0, 1),
            Affine::constant(c),
        );
        solve_linear(vec![1.0, -1.0], constraints)
    }

    #[test]
    fn distortion_cones_admit_exactly_the_singular_value_range() {
        let q = *Rotation3::from_euler_angles(0.4, -0.7, 1.9).matrix();
        let v = *Rotation3::from_euler_angles(-1.2, 0.3, 0.5).matrix();
        let a = q * Matrix3::from_diagonal(&Vector3::new(1.3, 1.1, 0.8)) * v.transpose();
        // R = Q Vᵀ is the polar rotation of A: Rᵀ A = V Σ Vᵀ, λmin = σmin.
        let (status, x) = extreme_bounds(a, q * v.transpose(), 2.0);
        assert_eq!(status, SolverStatus::Solved);
        assert!((x[0] - 1.3).abs() < 1e-7, "Γ = {} ≠ σmax", x[0]);
        assert!((x[1] - 0.8).abs() < 1e-7, "γ = {} ≠ σmin", x[1]);
        // γ c ≥ 1 cannot hold with γ ≤ σmin = 0.8 < 1/1.2.
        assert_eq!(
            extreme_bounds(a, q * v.transpose(), 1.2).0,
            SolverStatus::PrimalInfeasible
        );
    }
}
