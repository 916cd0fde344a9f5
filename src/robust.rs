//! M-estimation for residuals that may hold outliers (issue 17): the scale
//! of 2-D residual norms from their median, and Tukey's biweight, the
//! weights of iteratively reweighted least squares.

/// √(2 ln 2): the median norm of a 2-D standard Gaussian (Rayleigh).
const RAYLEIGH_MEDIAN: f64 = 1.177_410_022_515_474_7;
/// Tukey's biweight constant (95% efficiency at the Gaussian): weight 0
/// beyond this many σ̂.
pub const TUKEY: f64 = 4.685;

/// σ̂: the per-coordinate scale of 2-D residual norms `r`, from their median
/// (a Gaussian residual of σ per coordinate has median norm σ √(2 ln 2)),
/// and at least `floor`.
pub fn residual_scale(r: &[f64], floor: f64) -> f64 {
    let mut sorted: Vec<f64> = r.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median = match n {
        0 => 0.0,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    };
    (median / RAYLEIGH_MEDIAN).max(floor)
}

/// ω = ρ'(u)/u of Tukey's biweight at u = r / σ̂: (1 − (u/c)²)² below c, 0 beyond.
pub fn tukey_weight(r: f64, scale: f64) -> f64 {
    let u = r / (TUKEY * scale);
    if u < 1.0 {
        (1.0 - u * u).powi(2)
    } else {
        0.0
    }
}

/// The Tukey weights of residual norms `r` at their own scale (at least `floor`).
pub fn tukey_weights(r: &[f64], floor: f64) -> Vec<f64> {
    let scale = residual_scale(r, floor);
    r.iter().map(|&r| tukey_weight(r, scale)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn the_scale_of_gaussian_residuals_is_their_sigma() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, 2.5).unwrap();
        let r: Vec<f64> = (0..20_000)
            .map(|_| f64::hypot(noise.sample(&mut rng), noise.sample(&mut rng)))
            .collect();
        let scale = residual_scale(&r, 0.0);
        assert!((scale / 2.5 - 1.0).abs() < 0.02, "{scale}");
        // the floor holds, and a tenth of huge residuals barely moves it
        assert_eq!(residual_scale(&[0.0; 5], 1.0), 1.0);
        assert_eq!(residual_scale(&[], 0.5), 0.5);
        let mut spoiled = r.clone();
        spoiled[..2000].iter_mut().for_each(|x| *x = 1e6);
        assert!(residual_scale(&spoiled, 0.0) < 1.2 * scale);
    }

    #[test]
    fn tukey_weights_fall_from_one_to_zero() {
        assert_eq!(tukey_weight(0.0, 1.0), 1.0);
        assert!(tukey_weight(1.0, 1.0) > 0.9);
        assert!(tukey_weight(3.0, 1.0) < tukey_weight(2.0, 1.0));
        assert_eq!(tukey_weight(TUKEY, 1.0), 0.0);
        assert_eq!(tukey_weight(50.0, 1.0), 0.0);
        // only r / σ̂ matters
        assert!((tukey_weight(3.0, 2.0) - tukey_weight(1.5, 1.0)).abs() < 1e-15);
    }
}
