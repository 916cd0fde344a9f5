//! A uniform hash grid over points for radius and nearest-neighbour queries.

use crate::mesh::Vec3;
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

#[cfg(test)]
mod tests {
    use super::*;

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
