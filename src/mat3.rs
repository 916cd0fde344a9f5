//! Decompositions of 3×3 matrices by cyclic Jacobi rotations: the symmetric
//! eigenproblem (two-sided) and the SVD (one-sided, Hestenes).
//!
//! ADMM decomposes two 3×3 matrices per tet, image and iteration; nalgebra's
//! general-size routines (Householder tridiagonalisation, then implicit QR)
//! took over half of a `prior` fit's time. Jacobi on a 3×3 converges
//! quadratically in a few sweeps, to high relative accuracy, and handles
//! repeated and zero eigenvalues without special cases.

use nalgebra::{Matrix3, Vector3};

/// A = V diag(λ) Vᵀ for symmetric A: λ in descending order, V a rotation.
#[derive(Debug, Clone, Copy)]
pub struct SymmetricEigen3 {
    pub values: Vector3<f64>,
    pub vectors: Matrix3<f64>,
}

impl SymmetricEigen3 {
    /// The eigendecomposition of the symmetric part of `a`.
    pub fn new(a: &Matrix3<f64>) -> SymmetricEigen3 {
        SymmetricEigen3::from_start(a, &Matrix3::identity())
    }

    /// The same, with Jacobi started from the rotation `start`: the
    /// eigenvectors of a nearby matrix leave Vᵀ sym(a) V nearly diagonal, so
    /// a sweep or two finish it.
    pub fn from_start(a: &Matrix3<f64>, start: &Matrix3<f64>) -> SymmetricEigen3 {
        let mut m = start.transpose() * ((a + a.transpose()) * 0.5) * start;
        let mut v = *start;
        for _sweep in 0..64 {
            if m[(0, 1)] == 0.0 && m[(0, 2)] == 0.0 && m[(1, 2)] == 0.0 {
                break;
            }
            for (p, q, r) in [(0, 1, 2), (0, 2, 1), (1, 2, 0)] {
                rotate(&mut m, &mut v, p, q, r);
            }
        }
        // descending order, V kept a rotation
        let mut order = [0, 1, 2];
        order.sort_by(|&i, &j| m[(j, j)].total_cmp(&m[(i, i)]));
        let values = Vector3::new(
            m[(order[0], order[0])],
            m[(order[1], order[1])],
            m[(order[2], order[2])],
        );
        let mut vectors = Matrix3::from_columns(&[
            v.column(order[0]).into_owned(),
            v.column(order[1]).into_owned(),
            v.column(order[2]).into_owned(),
        ]);
        if vectors.determinant() < 0.0 {
            vectors.column_mut(2).neg_mut();
        }
        SymmetricEigen3 { values, vectors }
    }
}

/// One Jacobi rotation in the (p, q) plane that zeroes m_pq (Numerical
/// Recipes' update, r the third index), accumulated into v.
fn rotate(m: &mut Matrix3<f64>, v: &mut Matrix3<f64>, p: usize, q: usize, r: usize) {
    let apq = m[(p, q)];
    if apq == 0.0 {
        return;
    }
    let (app, aqq) = (m[(p, p)], m[(q, q)]);
    // negligible next to both diagonal entries: exactly zero from here on
    let g = 100.0 * apq.abs();
    if app.abs() + g == app.abs() && aqq.abs() + g == aqq.abs() {
        m[(p, q)] = 0.0;
        m[(q, p)] = 0.0;
        return;
    }
    let (t, c, s) = plane_rotation((aqq - app) / (2.0 * apq));
    m[(p, p)] = app - t * apq;
    m[(q, q)] = aqq + t * apq;
    m[(p, q)] = 0.0;
    m[(q, p)] = 0.0;
    let (arp, arq) = (m[(r, p)], m[(r, q)]);
    m[(r, p)] = c * arp - s * arq;
    m[(p, r)] = m[(r, p)];
    m[(r, q)] = s * arp + c * arq;
    m[(q, r)] = m[(r, q)];
    for k in 0..3 {
        let (vkp, vkq) = (v[(k, p)], v[(k, q)]);
        v[(k, p)] = c * vkp - s * vkq;
        v[(k, q)] = s * vkp + c * vkq;
    }
}

/// The Jacobi rotation for cot 2φ = `theta`: (t, c, s) = (tan φ, cos φ,
/// sin φ) with |φ| ≤ π/4, t the smaller root of t² + 2θt − 1 = 0.
fn plane_rotation(theta: f64) -> (f64, f64, f64) {
    let t = if theta.abs() > 1e150 {
        0.5 / theta
    } else {
        theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
    };
    let c = 1.0 / (t * t + 1.0).sqrt();
    (t, c, t * c)
}

/// X = U diag(σ) Vᵀ with U and V rotations and σ₁ ≥ σ₂ ≥ |σ₃|, where σ₃ < 0
/// exactly when det X < 0 (the signed SVD).
#[derive(Debug, Clone, Copy)]
pub struct Svd3 {
    pub u: Matrix3<f64>,
    pub sigma: Vector3<f64>,
    pub v: Matrix3<f64>,
}

impl Svd3 {
    /// The signed SVD of `x` by one-sided Jacobi (Hestenes): plane rotations
    /// V of the columns of B = XV until they are orthogonal to working
    /// precision, then σ_k = ‖b_k‖ and U from Gram–Schmidt on B.
    pub fn signed(x: &Matrix3<f64>) -> Svd3 {
        Svd3::signed_from(x, &Matrix3::identity())
    }

    /// The same, with the rotations started from the rotation `start`: the
    /// right singular vectors of a nearby matrix leave the columns of XV
    /// nearly orthogonal, so a sweep or two finish them.
    pub fn signed_from(x: &Matrix3<f64>, start: &Matrix3<f64>) -> Svd3 {
        let mut b = x * start;
        let mut v = *start;
        for _sweep in 0..32 {
            let mut rotated = false;
            for (p, q) in [(0, 1), (0, 2), (1, 2)] {
                let (alpha, beta) = (b.column(p).norm_squared(), b.column(q).norm_squared());
                let gamma = b.column(p).dot(&b.column(q));
                if gamma == 0.0 || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                let (_, c, s) = plane_rotation((beta - alpha) / (2.0 * gamma));
                for m in [&mut b, &mut v] {
                    for k in 0..3 {
                        let (mp, mq) = (m[(k, p)], m[(k, q)]);
                        m[(k, p)] = c * mp - s * mq;
                        m[(k, q)] = s * mp + c * mq;
                    }
                }
            }
            if !rotated {
                break;
            }
        }
        let norms = Vector3::new(b.column(0).norm(), b.column(1).norm(), b.column(2).norm());
        let mut order = [0, 1, 2];
        order.sort_by(|&i, &j| norms[j].total_cmp(&norms[i]));
        let mut v = Matrix3::from_columns(&order.map(|k| v.column(k).into_owned()));
        let mut b3 = b.column(order[2]).into_owned();
        if v.determinant() < 0.0 {
            v.column_mut(2).neg_mut();
            b3 = -b3;
        }
        let (s1, s2) = (norms[order[0]], norms[order[1]]);
        let u1 = if s1 > 0.0 {
            b.column(order[0]) / s1
        } else {
            Vector3::x()
        };
        let r2 = b.column(order[1]) - u1 * u1.dot(&b.column(order[1]));
        let u2 = if s2 > f64::EPSILON * s1 && r2.norm() > 0.0 {
            r2.normalize()
        } else {
            any_perpendicular(&u1)
        };
        let u3 = u1.cross(&u2);
        Svd3 {
            u: Matrix3::from_columns(&[u1, u2, u3]),
            sigma: Vector3::new(s1, s2, u3.dot(&b3)),
            v,
        }
    }

    /// The SVD with σ ≥ 0 (U a reflection when det X < 0).
    pub fn new(x: &Matrix3<f64>) -> Svd3 {
        Svd3::from_start(x, &Matrix3::identity())
    }

    /// [`Svd3::new`] started from `start`, as in [`Svd3::signed_from`].
    pub fn from_start(x: &Matrix3<f64>, start: &Matrix3<f64>) -> Svd3 {
        let mut svd = Svd3::signed_from(x, start);
        if svd.sigma.z < 0.0 {
            svd.sigma.z = -svd.sigma.z;
            svd.u.column_mut(2).neg_mut();
        }
        svd
    }
}

/// Whether the symmetric `a` is positive definite (Sylvester's criterion: its
/// leading principal minors are positive).
pub fn is_positive_definite(a: &Matrix3<f64>) -> bool {
    let minor2 = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
    a[(0, 0)] > 0.0 && minor2 > 0.0 && a.determinant() > 0.0
}

/// Whether σmax(x) < c, without a decomposition: c²I − xᵀx ≻ 0.
pub fn norm_below(x: &Matrix3<f64>, c: f64) -> bool {
    is_positive_definite(&(Matrix3::identity() * (c * c) - x.transpose() * x))
}

/// A unit vector perpendicular to the unit vector `u`.
fn any_perpendicular(u: &Vector3<f64>) -> Vector3<f64> {
    let axis = if u.x.abs() < 0.6 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let w = axis - u * u.dot(&axis);
    w.normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    fn random_rotation(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
        *Rotation3::from_euler_angles(
            rng.random_range(-3.0..3.0),
            rng.random_range(-1.5..1.5),
            rng.random_range(-3.0..3.0),
        )
        .matrix()
    }

    /// Matrices of every kind the solvers meet, with their signed singular
    /// values where known: random, near a rotation, rank-deficient,
    /// reflections, repeated and clustered singular values.
    fn cases(rng: &mut ChaCha8Rng) -> Vec<(Matrix3<f64>, Option<Vector3<f64>>)> {
        let mut out: Vec<(Matrix3<f64>, Option<Vector3<f64>>)> = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 1.0),
            Vector3::new(1.0, 1.0, -1.0),
            Vector3::new(2.0, 2.0, 2.0),
            Vector3::new(3.0, 0.0, 0.0),
        ]
        .map(|s| (Matrix3::from_diagonal(&s), Some(s)))
        .to_vec();
        for _ in 0..300 {
            out.push((Matrix3::from_fn(|_, _| rng.random_range(-2.0..2.0)), None));
            let (u, v) = (random_rotation(rng), random_rotation(rng));
            let spectra = [
                Vector3::new(1.0, 1.0, 1.0),
                Vector3::new(1.3, 1.3, 0.7),
                Vector3::new(1.0 + 1e-9, 1.0, 1.0 - 1e-9),
                Vector3::new(2.0, 1e-7, 0.0),
                Vector3::new(1.2, 0.9, -0.8),
                Vector3::new(1e-5, 1e-5, -1e-5),
                Vector3::new(
                    rng.random_range(0.5..2.0),
                    rng.random_range(0.5..2.0),
                    rng.random_range(-2.0..2.0),
                ),
            ];
            for s in spectra {
                out.push((u * Matrix3::from_diagonal(&s) * v.transpose(), Some(s)));
            }
        }
        out
    }

    fn is_rotation(r: &Matrix3<f64>) -> bool {
        (r.transpose() * r - Matrix3::identity()).norm() < 1e-12 && r.determinant() > 0.0
    }

    #[test]
    fn positive_definiteness_follows_the_smallest_eigenvalue() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let d = |a: f64, b: f64, c: f64| Matrix3::from_diagonal(&Vector3::new(a, b, c));
        assert!(is_positive_definite(&d(1.0, 2.0, 3.0)));
        assert!(!is_positive_definite(&d(1.0, 2.0, 0.0)));
        assert!(!is_positive_definite(&d(-1.0, -2.0, 3.0))); // det > 0, not PD
        for _ in 0..2000 {
            let r = random_rotation(&mut rng);
            let values = Vector3::from_fn(|_, _| rng.random_range(-1.0..2.0));
            let a = r * Matrix3::from_diagonal(&values) * r.transpose();
            if values.min().abs() > 1e-9 {
                assert_eq!(is_positive_definite(&a), values.min() > 0.0, "{values}");
            }
        }
    }

    #[test]
    fn the_eigendecomposition_reconstructs_and_matches_nalgebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (x, _) in cases(&mut rng) {
            let a = x.transpose() + x;
            let start = random_rotation(&mut rng);
            let cold = SymmetricEigen3::new(&a);
            for e in [cold, SymmetricEigen3::from_start(&a, &start)] {
                check_eigen(&a, &e);
            }
            // from a nearby matrix's vectors, as the solver starts it
            let nearby = SymmetricEigen3::new(&(a + Matrix3::identity() * 1e-3 + start * 1e-4));
            check_eigen(&a, &SymmetricEigen3::from_start(&a, &nearby.vectors));
        }
    }

    /// A rotation of eigenvectors reconstructing `a`, with nalgebra's eigenvalues.
    fn check_eigen(a: &Matrix3<f64>, e: &SymmetricEigen3) {
        assert!(is_rotation(&e.vectors));
        let back = e.vectors * Matrix3::from_diagonal(&e.values) * e.vectors.transpose();
        assert!((back - a).norm() <= 1e-13 * a.norm().max(1e-300), "{a}");
        assert!(e.values[0] >= e.values[1] && e.values[1] >= e.values[2]);
        let mut reference: Vec<f64> = a.symmetric_eigenvalues().iter().copied().collect();
        reference.sort_by(|p, q| q.total_cmp(p));
        for (value, expected) in e.values.iter().zip(&reference) {
            assert!((value - expected).abs() <= 1e-13 * a.norm().max(1e-300));
        }
    }

    #[test]
    fn the_signed_svd_reconstructs_with_rotations_and_matches_nalgebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for (x, spectrum) in cases(&mut rng) {
            let start = random_rotation(&mut rng);
            let nearby = Svd3::signed(&(x + start * 1e-4)).v;
            for start in [Matrix3::identity(), start, nearby] {
                check_svd(x, spectrum, &start);
            }
        }
    }

    /// Rotations U, V reconstructing x, with its (signed) spectrum.
    fn check_svd(x: Matrix3<f64>, spectrum: Option<Vector3<f64>>, start: &Matrix3<f64>) {
        let svd = Svd3::signed_from(&x, start);
        let scale = x.norm().max(1e-300);
        assert!(is_rotation(&svd.u) && is_rotation(&svd.v), "{x}");
        let back = svd.u * Matrix3::from_diagonal(&svd.sigma) * svd.v.transpose();
        assert!(
            (back - x).norm() <= 1e-12 * scale,
            "{x}: {}",
            (back - x).norm()
        );
        let s = svd.sigma;
        assert!(s[0] >= s[1] && s[1] >= s[2].abs() - 1e-15 * scale);
        if x.determinant().abs() > 1e-9 * scale.powi(3) {
            assert_eq!(s[2] < 0.0, x.determinant() < 0.0, "{x}");
        }
        let unsigned = Svd3::from_start(&x, start);
        // the constructed spectrum, else nalgebra's (which goes through
        // XᵀX and so is the less accurate of the two on rank-deficient X)
        let mut reference: Vec<f64> = match spectrum {
            Some(known) => known.iter().map(|v| v.abs()).collect(),
            None => x.singular_values().iter().copied().collect(),
        };
        reference.sort_by(|p, q| q.total_cmp(p));
        for k in 0..3 {
            let error = (unsigned.sigma[k] - reference[k]).abs();
            assert!(
                error <= 1e-12 * scale,
                "{x}: {} vs {reference:?}",
                unsigned.sigma
            );
        }
        let back = unsigned.u * Matrix3::from_diagonal(&unsigned.sigma) * unsigned.v.transpose();
        assert!((back - x).norm() <= 1e-12 * scale);
    }
}
