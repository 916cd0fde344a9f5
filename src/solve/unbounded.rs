//! The `unbounded` mode's convex problem (DESIGN.md §3.4): with no distortion
//! bounds the images decouple and each is a sparse linear least-squares
//! problem in U_i, solved through its normal equations by a sparse Cholesky
//! factorisation with a fill-reducing ordering (faer).

use super::{Bounds, ConvexProblem, ConvexSolution, ConvexSolver, ImageTerm, SolveError};
use crate::mesh::Vec3;
use crate::tet::deform::DeformationGradient;
use faer::prelude::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use rayon::prelude::*;
use std::time::Instant;

/// Solves `Bounds::None` problems exactly, one sparse Cholesky per image.
#[derive(Debug, Default, Clone)]
pub struct LeastSquaresSolver;

impl ConvexSolver for LeastSquaresSolver {
    fn solve(
        &mut self,
        problem: &ConvexProblem,
        _start: &[Vec<Vec3>],
    ) -> Result<ConvexSolution, SolveError> {
        if problem.bounds != Bounds::None {
            return Err(SolveError::Unsupported(
                "distortion bounds (use --solver sdp)",
            ));
        }
        let start = Instant::now();
        let laplacian = arap_normal_matrix(problem.gradient);
        let vertices = problem
            .images
            .par_iter()
            .map(|image| solve_image(problem.gradient, &laplacian, image, problem.lambda))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ConvexSolution {
            vertices,
            bounds: None,
            status: "Solved".into(),
            solved: true,
            iterations: 1,
            seconds: start.elapsed().as_secs_f64(),
        })
    }
}

/// Gᵀ W G as (row, col, value) entries of the n × n matrix, W = diag(w_j) per row of G.
fn arap_normal_matrix(gradient: &DeformationGradient) -> Vec<(usize, usize, f64)> {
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
    entries
}

/// Minimises Σⱼ wⱼ ‖A_j(U) − R_j‖² + λ Σₖ ‖M U αₖ + t − pₖ‖² + (v·u_pin − d)²
/// for one image: H x = b with x[3k + r] = U[k][r].
fn solve_image(
    gradient: &DeformationGradient,
    laplacian: &[(usize, usize, f64)],
    image: &ImageTerm,
    lambda: f64,
) -> Result<Vec<Vec3>, SolveError> {
    let n = gradient.operator.ncols();
    let mut h: Vec<Triplet<usize, usize, f64>> = Vec::with_capacity(3 * laplacian.len());
    let mut b = Mat::<f64>::zeros(3 * n, 1);
    // ARAP: per coordinate r, Gᵀ W G and Gᵀ W (rows r of the R_j).
    for &(a, c, value) in laplacian {
        for r in 0..3 {
            h.push(Triplet::new(3 * a + r, 3 * c + r, value));
        }
    }
    for (row, lane) in gradient.operator.row_iter().enumerate() {
        let (j, c) = (row / 3, row % 3);
        let w = gradient.weights[j];
        for (&k, &g) in lane.col_indices().iter().zip(lane.values()) {
            for r in 0..3 {
                b[(3 * k + r, 0)] += w * g * image.rotations[j][(r, c)];
            }
        }
    }
    // Positions: λ (α αᵀ) ⊗ (MᵀM) and λ α ⊗ Mᵀ(p − t).
    let mtm = image.projection.transpose() * image.projection;
    for (row, target) in &image.clicks {
        let pull = image.projection.transpose() * (target - image.translation);
        for &(a, alpha_a) in row {
            for r in 0..3 {
                b[(3 * a as usize + r, 0)] += lambda * alpha_a * pull[r];
            }
            for &(c, alpha_c) in row {
                for r in 0..3 {
                    for s in 0..3 {
                        let value = lambda * alpha_a * alpha_c * mtm[(r, s)];
                        h.push(Triplet::new(3 * a as usize + r, 3 * c as usize + s, value));
                    }
                }
            }
        }
    }
    // Pin the depth of one vertex along the viewing ray.
    let (pin, depth) = (image.pin.0 as usize, image.pin.1);
    for r in 0..3 {
        b[(3 * pin + r, 0)] += image.view[r] * depth;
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
    let llt = matrix
        .sp_cholesky(Side::Lower)
        .map_err(|e| SolveError::Singular(format!("{e:?}")))?;
    let x = llt.solve(&b);
    let u: Vec<Vec3> = (0..n)
        .map(|k| Vec3::new(x[(3 * k, 0)], x[(3 * k + 1, 0)], x[(3 * k + 2, 0)]))
        .collect();
    if u.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(SolveError::Singular("the solution is not finite".into()));
    }
    Ok(u)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tet::tests::cube;
    use nalgebra::{Matrix2x3, Matrix3, Rotation3, Vector2};

    fn orthographic(r: &Matrix3<f64>) -> (Matrix2x3<f64>, Vec3) {
        let m = Matrix2x3::from_rows(&[r.row(0), r.row(1)]) * 2.0;
        (m, r.row(2).transpose())
    }

    #[test]
    fn clicks_of_a_rigid_motion_are_matched_exactly_with_zero_energy() {
        let mesh = cube();
        let gradient = DeformationGradient::new(&mesh).unwrap();
        let rotation = *Rotation3::from_euler_angles(0.3, 0.5, -0.2).matrix();
        let moved: Vec<Vec3> = mesh
            .vertices
            .iter()
            .map(|v| rotation * v + Vec3::new(0.1, 0.2, 0.3))
            .collect();
        let camera = *Rotation3::from_euler_angles(-0.4, 0.2, 0.9).matrix();
        let (projection, view) = orthographic(&camera);
        let translation = Vector2::new(0.5, -0.25);
        let clicks = (0..mesh.vertices.len())
            .map(|k| (vec![(k as u32, 1.0)], projection * moved[k] + translation))
            .collect();
        let image = ImageTerm {
            projection,
            translation,
            view,
            pin: (0, view.dot(&moved[0])),
            clicks,
            rotations: vec![rotation; mesh.tets.len()],
        };
        let problem = ConvexProblem {
            gradient: &gradient,
            images: vec![image],
            lambda: 10.0,
            bounds: Bounds::None,
        };
        let solution = LeastSquaresSolver
            .solve(&problem, std::slice::from_ref(&mesh.vertices))
            .unwrap();
        let u = &solution.vertices[0];
        assert!(u.iter().zip(&moved).all(|(a, b)| (a - b).norm() < 1e-9));
        assert!(problem.energy(&solution.vertices, None).total < 1e-18);
    }

    #[test]
    fn the_solution_is_a_stationary_point_of_the_energy() {
        let mesh = cube();
        let gradient = DeformationGradient::new(&mesh).unwrap();
        let (projection, view) = orthographic(&Matrix3::identity());
        // pull one corner away: a non-rigid target
        let clicks = vec![
            (vec![(0, 1.0)], Vector2::new(0.0, 0.0)),
            (vec![(7, 1.0)], Vector2::new(3.0, 3.0)),
            (vec![(3, 0.5), (5, 0.5)], Vector2::new(2.0, 1.0)),
        ];
        let image = ImageTerm {
            projection,
            translation: Vector2::zeros(),
            view,
            pin: (0, 0.0),
            clicks,
            rotations: vec![Matrix3::identity(); mesh.tets.len()],
        };
        let problem = ConvexProblem {
            gradient: &gradient,
            images: vec![image],
            lambda: 10.0,
            bounds: Bounds::None,
        };
        let u = LeastSquaresSolver.solve(&problem, &[]).unwrap().vertices;
        let f = |u: &[Vec<Vec3>]| problem.energy(u, None).total;
        let base = f(&u);
        for k in 0..mesh.vertices.len() {
            for r in 0..3 {
                let mut moved = u.clone();
                moved[0][k][r] += 1e-4;
                // a minimum: no coordinate step lowers f (the pin term is ≥ 0 and
                // zero at the solution, so it is left out of `energy` safely)
                assert!(f(&moved) >= base - 1e-12, "vertex {k} coordinate {r}");
            }
        }
        assert!(base > 1e-3, "the target is not reachable rigidly");
    }

    #[test]
    fn bounded_problems_are_refused() {
        let mesh = cube();
        let gradient = DeformationGradient::new(&mesh).unwrap();
        let problem = ConvexProblem {
            gradient: &gradient,
            images: vec![],
            lambda: 10.0,
            bounds: Bounds::Fixed(vec![1.1; mesh.tets.len()]),
        };
        assert!(matches!(
            LeastSquaresSolver.solve(&problem, &[]),
            Err(SolveError::Unsupported(_))
        ));
    }
}
