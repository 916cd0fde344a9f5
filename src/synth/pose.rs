//! Articulated poses and linear blend skinning.

use super::skeleton::Skeleton;
use super::skinning::SkinWeights;
use crate::mesh::{SurfaceMesh, Vec3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, RngExt};

/// A rotation of every joint about its rest position, in rest-pose axes,
/// applied on top of its parent's motion. The root stays put.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub rotations: Vec<UnitQuaternion<f64>>,
}

impl Pose {
    /// The rest pose.
    pub fn rest(skeleton: &Skeleton) -> Pose {
        Pose {
            rotations: vec![UnitQuaternion::identity(); skeleton.joints.len()],
        }
    }

    /// A random plausible articulation of [`Skeleton::quadruped`], as angles
    /// in degrees about X (flexion; a positive angle turns forward-pointing
    /// bones down, backward-pointing ones up and downward-pointing ones
    /// back), then Y (turn) and Z (roll):
    /// - spine and chest: ±10° each way;
    /// - neck: −20..25° about X, ±25° about Y; head: ±20°, ±30°, ±15°;
    /// - tail: a shared curl of −10..25° and sway of ±20° per joint, ±6°
    ///   jitter;
    /// - shoulders −25..15° and hips −15..25° about X (front legs reach
    ///   forward, hind legs back, so they stay apart), spread outward 0-8°;
    /// - knees and elbows flexed 20-70°, ankles and wrists counter-flexed by
    ///   30-90% of that, paws ±15°.
    pub fn sample(skeleton: &Skeleton, rng: &mut impl Rng) -> Pose {
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
        let (curl, sway) = (u(-10.0, 25.0), u(-20.0, 20.0));
        let mut flex = 0.0;
        let mut rotations = Vec::with_capacity(skeleton.joints.len());
        for joint in &skeleton.joints {
            let name = joint.name.as_str();
            let (kind, outward) = match (name.strip_suffix("_l"), name.strip_suffix("_r")) {
                (Some(kind), _) => (kind, 1.0),
                (_, Some(kind)) => (kind, -1.0),
                _ => (name, 0.0),
            };
            let [x, y, z] = match kind {
                "spine" | "chest" => [u(-10.0, 10.0), u(-10.0, 10.0), u(-10.0, 10.0)],
                "neck" => [u(-20.0, 25.0), u(-25.0, 25.0), 0.0],
                "head" => [u(-20.0, 20.0), u(-30.0, 30.0), u(-15.0, 15.0)],
                _ if kind.starts_with("tail") => [curl + u(-6.0, 6.0), sway + u(-6.0, 6.0), 0.0],
                "shoulder" => [u(-25.0, 15.0), 0.0, outward * u(0.0, 8.0)],
                "hip" => [u(-15.0, 25.0), 0.0, outward * u(0.0, 8.0)],
                // Knees fold backwards (+X), elbows forwards (−X).
                "knee" => {
                    flex = u(20.0, 70.0);
                    [flex, 0.0, 0.0]
                }
                "elbow" => {
                    flex = -u(20.0, 70.0);
                    [flex, 0.0, 0.0]
                }
                "ankle" | "wrist" => [-flex * u(0.3, 0.9), 0.0, 0.0],
                "front_paw" | "hind_paw" => [u(-15.0, 15.0), 0.0, 0.0],
                _ => [0.0; 3], // the root
            };
            let about = |axis: nalgebra::Unit<Vec3>, degrees: f64| {
                UnitQuaternion::from_axis_angle(&axis, degrees.to_radians())
            };
            rotations.push(
                about(Vec3::y_axis(), y) * about(Vec3::x_axis(), x) * about(Vec3::z_axis(), z),
            );
        }
        Pose { rotations }
    }

    /// Per joint, the rigid motion from rest to this pose.
    pub fn joint_transforms(&self, skeleton: &Skeleton) -> Vec<Isometry3<f64>> {
        let mut world: Vec<Isometry3<f64>> = Vec::with_capacity(skeleton.joints.len());
        for (joint, rotation) in skeleton.joints.iter().zip(&self.rotations) {
            let about = Translation3::from(joint.position);
            let local = about
                * Isometry3::from_parts(Translation3::identity(), *rotation)
                * about.inverse();
            let parent = joint.parent.map_or(Isometry3::identity(), |p| world[p]);
            world.push(parent * local);
        }
        world
    }

    /// `mesh` (the rest template) deformed by linear blend skinning.
    pub fn skin(
        &self,
        skeleton: &Skeleton,
        weights: &SkinWeights,
        mesh: &SurfaceMesh,
    ) -> SurfaceMesh {
        let transforms = self.joint_transforms(skeleton);
        let positions = mesh
            .positions
            .iter()
            .enumerate()
            .map(|(v, x)| {
                let p = nalgebra::Point3::from(*x);
                weights
                    .of(v)
                    .iter()
                    .map(|&(j, w)| (transforms[j] * p).coords * w)
                    .sum()
            })
            .collect();
        SurfaceMesh::new(positions, mesh.faces.clone())
    }

    /// Joint positions in this pose.
    pub fn joint_positions(&self, skeleton: &Skeleton) -> Vec<Vec3> {
        self.joint_transforms(skeleton)
            .iter()
            .zip(&skeleton.joints)
            .map(|(t, j)| t * nalgebra::Point3::from(j.position))
            .map(|p| p.coords)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn rest_pose_moves_nothing() {
        let s = Skeleton::quadruped();
        let rest = Pose::rest(&s);
        assert!(rest
            .joint_transforms(&s)
            .iter()
            .all(|t| *t == Isometry3::identity()));
    }

    #[test]
    fn a_joint_turns_its_subtree_about_itself() {
        let s = Skeleton::quadruped();
        let mut pose = Pose::rest(&s);
        let knee = s.index("knee_l").unwrap();
        pose.rotations[knee] = UnitQuaternion::from_axis_angle(&Vec3::x_axis(), 0.5);
        let before: Vec<Vec3> = s.joints.iter().map(|j| j.position).collect();
        let after = pose.joint_positions(&s);
        let ankle = s.index("ankle_l").unwrap();
        for (j, joint) in s.joints.iter().enumerate() {
            let in_subtree = s.chain(j).contains(&knee) && j != knee;
            assert_eq!(in_subtree, before[j] != after[j], "{}", joint.name);
        }
        let span = |p: &[Vec3]| (p[ankle] - p[knee]).norm();
        assert!((span(&before) - span(&after)).abs() < 1e-12);
        let turned = (before[ankle] - before[knee]).angle(&(after[ankle] - after[knee]));
        assert!((turned - 0.5).abs() < 1e-12);
    }

    #[test]
    fn sampling_is_seeded() {
        let s = Skeleton::quadruped();
        let draw = |seed| Pose::sample(&s, &mut rand::rngs::ChaCha8Rng::seed_from_u64(seed));
        assert_eq!(draw(7), draw(7));
        assert_ne!(draw(7), draw(8));
    }
}
