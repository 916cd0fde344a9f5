//! The hidden skeleton of the synthetic quadruped.
//!
//! Axes: +Y up (the paws stand on y = 0), +Z forward (the head), +X the
//! animal's left; right-handed, as glTF expects.

use crate::mesh::Vec3;

/// One joint. Its bone runs from `position` to `tip` (the rest position of
/// its first child, or the end of the body part for a leaf).
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Index of the parent joint; `None` for the root.
    pub parent: Option<usize>,
    /// Rest position, template coordinates.
    pub position: Vec3,
    /// Rest position of the far end of this joint's bone.
    pub tip: Vec3,
    /// Half-width of the skinning blend window across this joint.
    pub blend: f64,
}

impl Joint {
    /// Unit direction of the bone.
    pub fn direction(&self) -> Vec3 {
        (self.tip - self.position).normalize()
    }
}

/// A joint tree with parents listed before their children.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    pub joints: Vec<Joint>,
}

/// Which side of the animal a limb is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// +X.
    Left,
    /// −X.
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// Sign of the X coordinate on this side.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    /// Suffix of joint names on this side.
    pub fn suffix(self) -> &'static str {
        match self {
            Side::Left => "l",
            Side::Right => "r",
        }
    }
}

/// Lateral offset of the legs from the midline.
const LEG_X: f64 = 0.11;

impl Skeleton {
    /// The quadruped's rest skeleton: a spine (pelvis → spine → chest → neck
    /// → head), a four-joint tail, and per leg shoulder/hip, elbow/knee,
    /// wrist/ankle and paw. Names: `pelvis, spine, chest, neck, head,
    /// tail1..tail4, {shoulder,elbow,wrist,front_paw}_{l,r},
    /// {hip,knee,ankle,hind_paw}_{l,r}` (l = +X).
    pub fn quadruped() -> Skeleton {
        let mut b = Builder::default();
        let pelvis = b.add("pelvis", None, [0.0, 0.66, -0.28], 0.0);
        let spine = b.add("spine", Some(pelvis), [0.0, 0.67, -0.10], 0.06);
        let chest = b.add("chest", Some(spine), [0.0, 0.67, 0.04], 0.05);
        let neck = b.add("neck", Some(chest), [0.0, 0.72, 0.30], 0.05);
        let head = b.add("head", Some(neck), [0.0, 0.88, 0.44], 0.04);
        b.end(head, [0.0, 0.87, 0.64]);
        let mut parent = pelvis;
        for (k, p) in [
            [0.0, 0.71, -0.38],
            [0.0, 0.74, -0.58],
            [0.0, 0.77, -0.74],
            [0.0, 0.81, -0.90],
        ]
        .into_iter()
        .enumerate()
        {
            parent = b.add(&format!("tail{}", k + 1), Some(parent), p, 0.03);
        }
        b.end(parent, [0.0, 0.86, -1.04]);
        for side in Side::BOTH {
            let x = side.sign() * LEG_X;
            let s = side.suffix();
            let shoulder = b.add(
                &format!("shoulder_{s}"),
                Some(chest),
                [x, 0.64, 0.24],
                0.035,
            );
            let elbow = b.add(&format!("elbow_{s}"), Some(shoulder), [x, 0.38, 0.17], 0.04);
            let wrist = b.add(&format!("wrist_{s}"), Some(elbow), [x, 0.12, 0.22], 0.035);
            let paw = b.add(
                &format!("front_paw_{s}"),
                Some(wrist),
                [x, 0.045, 0.24],
                0.025,
            );
            b.end(paw, [x, 0.035, 0.32]);
        }
        for side in Side::BOTH {
            let x = side.sign() * LEG_X;
            let s = side.suffix();
            let hip = b.add(&format!("hip_{s}"), Some(pelvis), [x, 0.64, -0.28], 0.035);
            let knee = b.add(&format!("knee_{s}"), Some(hip), [x, 0.36, -0.19], 0.04);
            let ankle = b.add(&format!("ankle_{s}"), Some(knee), [x, 0.15, -0.34], 0.035);
            let paw = b.add(
                &format!("hind_paw_{s}"),
                Some(ankle),
                [x, 0.045, -0.30],
                0.025,
            );
            b.end(paw, [x, 0.035, -0.22]);
        }
        b.finish()
    }

    /// The index of the joint called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The joint called `name`; panics when there is none (for the fixed
    /// quadruped's own names).
    pub fn joint(&self, name: &str) -> &Joint {
        &self.joints[self
            .index(name)
            .unwrap_or_else(|| panic!("no joint {name:?}"))]
    }

    /// The joints from the root down to `joint`, inclusive.
    pub fn chain(&self, joint: usize) -> Vec<usize> {
        let mut chain = vec![joint];
        while let Some(p) = self.joints[*chain.last().unwrap()].parent {
            chain.push(p);
        }
        chain.reverse();
        chain
    }
}

/// Adds joints in order; a joint's tip defaults to its first child.
#[derive(Default)]
struct Builder {
    joints: Vec<Joint>,
    has_tip: Vec<bool>,
}

impl Builder {
    fn add(&mut self, name: &str, parent: Option<usize>, p: [f64; 3], blend: f64) -> usize {
        let position = Vec3::from(p);
        if let Some(q) = parent {
            if !self.has_tip[q] {
                self.end(q, p);
            }
        }
        self.joints.push(Joint {
            name: name.to_owned(),
            parent,
            position,
            tip: position,
            blend,
        });
        self.has_tip.push(false);
        self.joints.len() - 1
    }

    fn end(&mut self, joint: usize, tip: [f64; 3]) {
        self.joints[joint].tip = Vec3::from(tip);
        self.has_tip[joint] = true;
    }

    fn finish(self) -> Skeleton {
        debug_assert!(self.has_tip.iter().all(|&t| t), "every bone has a tip");
        Skeleton {
            joints: self.joints,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadruped_has_the_documented_joints() {
        let s = Skeleton::quadruped();
        assert_eq!(s.joints.len(), 25);
        for name in ["pelvis", "tail4", "knee_r", "front_paw_l", "hind_paw_r"] {
            assert!(s.index(name).is_some(), "{name}");
        }
        for (i, j) in s.joints.iter().enumerate() {
            assert!(
                j.parent.is_none_or(|p| p < i),
                "{} after its parent",
                j.name
            );
            assert!((j.tip - j.position).norm() > 0.05, "{} has a bone", j.name);
        }
        let chain: Vec<&str> = s
            .chain(s.index("hind_paw_l").unwrap())
            .iter()
            .map(|&j| s.joints[j].name.as_str())
            .collect();
        assert_eq!(
            chain,
            ["pelvis", "hip_l", "knee_l", "ankle_l", "hind_paw_l"]
        );
        assert_eq!(s.joint("pelvis").tip, s.joint("spine").position);
    }
}
