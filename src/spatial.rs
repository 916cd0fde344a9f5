//! Point sets: a uniform hash grid for radius and nearest-neighbour queries,
//! and k-means clustering in any dimension.

use crate::mesh::Vec3;
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OVector, U1};
use rand::{Rng, RngExt};
use std::collections::HashMap;

/// Points bucketed into cubic cells of a fixed size.
#[derive(Debug, Clone)]
pub struct PointGrid {
    cell: f64,
    cells: HashMap<[i64; 3], Vec<usize>>,
    points: Vec<Vec3>,
}

impl PointGrid {
    /// An empty grid with cells of edge `cell` (> 0).
    pub fn new(cell: f64) -> PointGrid {
        assert!(cell > 0.0 && cell.is_finite(), "grid cell must be positive");
        PointGrid {
            cell,
            cells: HashMap::new(),
            points: Vec::new(),
        }
    }

    /// A grid holding `points` (indices are their positions in the slice).
    pub fn from_points(points: &[Vec3], cell: f64) -> PointGrid {
        let mut grid = PointGrid::new(cell);
        for p in points {
            grid.insert(*p);
        }
        grid
    }

    fn key(&self, p: &Vec3) -> [i64; 3] {
        [0, 1, 2].map(|k| (p[k] / self.cell).floor() as i64)
    }

    /// Adds a point and returns its index.
    pub fn insert(&mut self, p: Vec3) -> usize {
        let index = self.points.len();
        self.cells.entry(self.key(&p)).or_default().push(index);
        self.points.push(p);
        index
    }

    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// Indices of the points within `radius` of `q`.
    pub fn within(&self, q: &Vec3, radius: f64) -> impl Iterator<Item = usize> + '_ {
        let reach = (radius / self.cell).ceil() as i64;
        let [x, y, z] = self.key(q);
        let q = *q;
        (-reach..=reach)
            .flat_map(move |dx| {
                (-reach..=reach)
                    .flat_map(move |dy| (-reach..=reach).map(move |dz| [x + dx, y + dy, z + dz]))
            })
            .filter_map(|k| self.cells.get(&k))
            .flatten()
            .copied()
            .filter(move |&i| (self.points[i] - q).norm() <= radius)
    }

    /// Whether any point lies strictly closer than `radius` to `q`.
    pub fn any_within(&self, q: &Vec3, radius: f64) -> bool {
        self.within(q, radius)
            .any(|i| (self.points[i] - q).norm() < radius)
    }

    /// The index of the point nearest to `q` (None when the grid is empty).
    pub fn nearest(&self, q: &Vec3) -> Option<usize> {
        if self.points.is_empty() {
            return None;
        }
        let mut radius = self.cell;
        loop {
            let best = self.within(q, radius).min_by(|&a, &b| {
                (self.points[a] - q)
                    .norm()
                    .total_cmp(&(self.points[b] - q).norm())
            });
            if let Some(b) = best {
                return Some(b);
            }
            radius *= 2.0;
        }
    }
}

/// A partition of points by [`kmeans`].
#[derive(Debug, Clone, PartialEq)]
pub struct Clusters {
    /// The cluster of every point.
    pub labels: Vec<usize>,
    /// The sum of squared distances of the points to their clusters' means.
    pub spread: f64,
}

/// Lloyd's k-means of `points` (3-D positions, or rows of a spectral
/// embedding) into `k` clusters from a k-means++ start drawn from `rng`.
/// Every cluster is non-empty when the points have at least `k` distinct
/// positions.
pub fn kmeans<D: Dim>(points: &[OVector<f64, D>], k: usize, rng: &mut impl Rng) -> Clusters
where
    DefaultAllocator: Allocator<D>,
{
    let mut centres = vec![points[rng.random_range(0..points.len())].clone()];
    let nearest = |centres: &[OVector<f64, D>], p: &OVector<f64, D>| {
        centres
            .iter()
            .enumerate()
            .map(|(c, x)| (c, (p - x).norm_squared()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("at least one centre")
    };
    while centres.len() < k {
        let weights: Vec<f64> = points.iter().map(|p| nearest(&centres, p).1).collect();
        let total: f64 = weights.iter().sum();
        let mut pick = rng.random_range(0.0..1.0) * total;
        let next = weights
            .iter()
            .position(|&w| {
                pick -= w;
                pick < 0.0 && w > 0.0
            })
            .unwrap_or_else(|| rng.random_range(0..points.len()));
        centres.push(points[next].clone());
    }
    let zero = OVector::<f64, D>::zeros_generic(points[0].shape_generic().0, U1);
    let mut labels = vec![0; points.len()];
    for _ in 0..100 {
        let next: Vec<usize> = points.iter().map(|p| nearest(&centres, p).0).collect();
        let (mut sum, mut count) = (vec![zero.clone(); k], vec![0usize; k]);
        for (p, &c) in points.iter().zip(&next) {
            sum[c] += p;
            count[c] += 1;
        }
        for c in 0..k {
            if count[c] > 0 {
                centres[c] = &sum[c] / count[c] as f64;
            }
        }
        let done = next == labels;
        labels = next;
        if done {
            break;
        }
    }
    // the centres are the means of the final labels
    let spread = points
        .iter()
        .zip(&labels)
        .map(|(p, &c)| (p - &centres[c]).norm_squared())
        .sum();
    Clusters { labels, spread }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;
    use rand::rngs::ChaCha8Rng;
    use rand::SeedableRng;

    #[test]
    fn kmeans_separates_clusters_in_three_and_more_dimensions() {
        let mut points = Vec::new();
        for c in 0..4 {
            for i in 0..25 {
                let t = i as f64 / 25.0;
                points.push(Vec3::new(10.0 * c as f64 + t, t * t, 0.0));
            }
        }
        let wide: Vec<DVector<f64>> = points
            .iter()
            .map(|p| DVector::from_vec(vec![p.x, p.y, p.z, -p.x, 0.5]))
            .collect();
        for Clusters { labels, .. } in [
            kmeans(&points, 4, &mut ChaCha8Rng::seed_from_u64(5)),
            kmeans(&wide, 4, &mut ChaCha8Rng::seed_from_u64(5)),
        ] {
            for c in 0..4 {
                let block = &labels[25 * c..25 * (c + 1)];
                assert!(
                    block.iter().all(|&l| l == block[0]),
                    "cluster {c}: {block:?}"
                );
            }
            let mut distinct = labels.clone();
            distinct.sort_unstable();
            distinct.dedup();
            assert_eq!(distinct.len(), 4);
        }
    }

    #[test]
    fn radius_and_nearest_queries_match_brute_force() {
        let points: Vec<Vec3> = (0..500)
            .map(|i| {
                let t = i as f64;
                Vec3::new((t * 0.37).sin(), (t * 0.71).cos(), (t * 0.13).sin() * 0.5)
            })
            .collect();
        let grid = PointGrid::from_points(&points, 0.1);
        let q = Vec3::new(0.2, -0.1, 0.05);
        let mut found: Vec<usize> = grid.within(&q, 0.3).collect();
        found.sort_unstable();
        let expected: Vec<usize> = (0..points.len())
            .filter(|&i| (points[i] - q).norm() <= 0.3)
            .collect();
        assert_eq!(found, expected);
        let far = Vec3::new(5.0, 5.0, 5.0);
        let brute = (0..points.len())
            .min_by(|&a, &b| {
                (points[a] - far)
                    .norm()
                    .total_cmp(&(points[b] - far).norm())
            })
            .unwrap();
        assert_eq!(grid.nearest(&far), Some(brute));
    }
}
