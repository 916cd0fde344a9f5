//! Anderson acceleration (type II, Walker & Ni 2011) of a fixed-point
//! iteration x ↦ G(x), as used on ADMM by Zhang, Peng et al. ("Accelerating
//! ADMM for efficient simulation and optimization", 2019): from the last few
//! pairs (xₖ, G(xₖ)) it extrapolates to the point whose residual
//! G(x) − x the history predicts smallest. The caller keeps it safe by
//! checking a residual and [`Anderson::reset`]ting when a step did not help.

use std::collections::VecDeque;

#[derive(Debug, Clone)]
pub struct Anderson {
    memory: usize,
    /// The last G(x) and G(x) − x.
    last: Option<(Vec<f64>, Vec<f64>)>,
    /// Differences of successive G(x) and of successive residuals.
    dg: VecDeque<Vec<f64>>,
    df: VecDeque<Vec<f64>>,
}

impl Anderson {
    pub fn new(memory: usize) -> Anderson {
        Anderson {
            memory,
            last: None,
            dg: VecDeque::new(),
            df: VecDeque::new(),
        }
    }

    /// Forgets the history: the next call returns G(x) itself.
    pub fn reset(&mut self) {
        self.last = None;
        self.dg.clear();
        self.df.clear();
    }

    /// The next iterate after x with image `g` = G(x).
    pub fn next(&mut self, x: &[f64], g: Vec<f64>) -> Vec<f64> {
        let f: Vec<f64> = g.iter().zip(x).map(|(g, x)| g - x).collect();
        if let Some((g_last, f_last)) = self.last.take() {
            self.dg
                .push_back(g.iter().zip(&g_last).map(|(a, b)| a - b).collect());
            self.df
                .push_back(f.iter().zip(&f_last).map(|(a, b)| a - b).collect());
            if self.df.len() > self.memory {
                self.dg.pop_front();
                self.df.pop_front();
            }
        }
        let k = self.df.len();
        let mut next = g.clone();
        if k > 0 {
            // min ‖f − ΔF γ‖ by the (slightly regularised) normal equations
            let mut gram = nalgebra::DMatrix::<f64>::zeros(k, k);
            let mut rhs = nalgebra::DVector::<f64>::zeros(k);
            for a in 0..k {
                rhs[a] = dot(&self.df[a], &f);
                for b in a..k {
                    let value = dot(&self.df[a], &self.df[b]);
                    gram[(a, b)] = value;
                    gram[(b, a)] = value;
                }
            }
            let scale = (0..k).map(|a| gram[(a, a)]).fold(0.0, f64::max);
            for a in 0..k {
                gram[(a, a)] += 1e-10 * scale.max(1e-300);
            }
            if let Some(gamma) = gram.cholesky().map(|c| c.solve(&rhs)) {
                if gamma.iter().all(|v| v.is_finite()) {
                    for (a, dg) in self.dg.iter().enumerate() {
                        for (n, d) in next.iter_mut().zip(dg) {
                            *n -= gamma[a] * d;
                        }
                    }
                }
            }
        }
        self.last = Some((g, f));
        next
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_linear_contraction_is_solved_in_few_steps() {
        // G(x) = M x + b with a slow contraction: plain iteration needs
        // hundreds of steps, Anderson with memory ≥ dimension a handful.
        let m = [[0.99, 0.01, 0.0], [0.0, 0.98, 0.01], [0.0, 0.0, 0.97]];
        let b = [1.0, -2.0, 0.5];
        let g = |x: &[f64]| -> Vec<f64> {
            (0..3)
                .map(|r| (0..3).map(|c| m[r][c] * x[c]).sum::<f64>() + b[r])
                .collect()
        };
        let mut anderson = Anderson::new(5);
        let mut x = vec![0.0; 3];
        let mut steps = 0;
        while steps < 50 {
            let gx = g(&x);
            let residual: f64 = gx.iter().zip(&x).map(|(a, b)| (a - b).abs()).sum();
            if residual < 1e-10 {
                break;
            }
            x = anderson.next(&x, gx);
            steps += 1;
        }
        assert!(steps < 10, "{steps} steps");
        let fixed = g(&x);
        assert!(fixed.iter().zip(&x).all(|(a, b)| (a - b).abs() < 1e-9));
    }
}
