//! The quadruped's implicit shape: a smooth union of round cones, ellipsoids
//! and rounded triangles laid along the [`Skeleton`]. Negative inside.

use super::skeleton::{Side, Skeleton};
use crate::mesh::{Aabb, Vec3};

/// The body part a template vertex belongs to (the primitive nearest to it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BodyPart {
    Torso,
    Neck,
    Head,
    LeftEar,
    RightEar,
    Tail,
    FrontLeftLeg,
    FrontRightLeg,
    HindLeftLeg,
    HindRightLeg,
}

impl BodyPart {
    pub const ALL: [BodyPart; 10] = [
        BodyPart::Torso,
        BodyPart::Neck,
        BodyPart::Head,
        BodyPart::LeftEar,
        BodyPart::RightEar,
        BodyPart::Tail,
        BodyPart::FrontLeftLeg,
        BodyPart::FrontRightLeg,
        BodyPart::HindLeftLeg,
        BodyPart::HindRightLeg,
    ];

    /// The joint where this part begins.
    pub fn first_joint(self) -> &'static str {
        match self {
            BodyPart::Torso => "pelvis",
            BodyPart::Neck => "neck",
            BodyPart::Head | BodyPart::LeftEar | BodyPart::RightEar => "head",
            BodyPart::Tail => "tail1",
            BodyPart::FrontLeftLeg => "shoulder_l",
            BodyPart::FrontRightLeg => "shoulder_r",
            BodyPart::HindLeftLeg => "hip_l",
            BodyPart::HindRightLeg => "hip_r",
        }
    }

    /// The last joint of the chain that moves this part.
    pub fn end_joint(self) -> &'static str {
        match self {
            BodyPart::Torso => "chest",
            BodyPart::Neck => "neck",
            BodyPart::Head | BodyPart::LeftEar | BodyPart::RightEar => "head",
            BodyPart::Tail => "tail4",
            BodyPart::FrontLeftLeg => "front_paw_l",
            BodyPart::FrontRightLeg => "front_paw_r",
            BodyPart::HindLeftLeg => "hind_paw_l",
            BodyPart::HindRightLeg => "hind_paw_r",
        }
    }

    fn front_leg(side: Side) -> BodyPart {
        match side {
            Side::Left => BodyPart::FrontLeftLeg,
            Side::Right => BodyPart::FrontRightLeg,
        }
    }

    fn hind_leg(side: Side) -> BodyPart {
        match side {
            Side::Left => BodyPart::HindLeftLeg,
            Side::Right => BodyPart::HindRightLeg,
        }
    }
}

/// Rest radii of the limbs (template units; the template's bounding-box
/// diagonal is about 2.1).
mod radius {
    pub const UPPER_ARM: [f64; 2] = [0.075, 0.058];
    pub const FOREARM: [f64; 2] = [0.058, 0.054];
    pub const THIGH: [f64; 2] = [0.08, 0.062];
    pub const SHIN: [f64; 2] = [0.062, 0.054];
    pub const TAIL: [f64; 5] = [0.045, 0.042, 0.039, 0.036, 0.034];
    /// Half the thickness of an ear.
    pub const EAR: f64 = 0.022;
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Shape {
    /// A cone from `a` (radius `ra`) to `b` (radius `rb`) capped by spheres.
    RoundCone { a: Vec3, b: Vec3, ra: f64, rb: f64 },
    /// An axis-aligned ellipsoid.
    Ellipsoid { center: Vec3, radii: Vec3 },
    /// The points within `radius` of a triangle.
    RoundTriangle { corners: [Vec3; 3], radius: f64 },
}

impl Shape {
    /// Signed distance (a bound for the ellipsoid), negative inside.
    fn distance(&self, p: &Vec3) -> f64 {
        match *self {
            Shape::RoundCone { a, b, ra, rb } => round_cone(p, &a, &b, ra, rb),
            Shape::Ellipsoid { center, radii } => {
                let q = p - center;
                let k0 = q.component_div(&radii).norm();
                let k1 = q.component_div(&radii.component_mul(&radii)).norm();
                if k1 == 0.0 {
                    -radii.min()
                } else {
                    k0 * (k0 - 1.0) / k1
                }
            }
            Shape::RoundTriangle { corners, radius } => triangle_distance(p, &corners) - radius,
        }
    }

    fn bounds(&self) -> Aabb {
        let around = |c: &Vec3, r: f64| Aabb {
            min: c.add_scalar(-r),
            max: c.add_scalar(r),
        };
        let union = |x: Aabb, y: Aabb| Aabb {
            min: x.min.inf(&y.min),
            max: x.max.sup(&y.max),
        };
        match *self {
            Shape::RoundCone { a, b, ra, rb } => union(around(&a, ra), around(&b, rb)),
            Shape::Ellipsoid { center, radii } => Aabb {
                min: center - radii,
                max: center + radii,
            },
            Shape::RoundTriangle { corners, radius } => corners
                .iter()
                .map(|c| around(c, radius))
                .reduce(union)
                .unwrap(),
        }
    }
}

/// Exact signed distance to a round cone (after Inigo Quilez).
fn round_cone(p: &Vec3, a: &Vec3, b: &Vec3, ra: f64, rb: f64) -> f64 {
    let ba = b - a;
    let l2 = ba.norm_squared();
    let rr = ra - rb;
    let a2 = l2 - rr * rr;
    let il2 = 1.0 / l2;
    let pa = p - a;
    let y = pa.dot(&ba);
    let z = y - l2;
    let x2 = (pa * l2 - ba * y).norm_squared();
    let y2 = y * y * l2;
    let z2 = z * z * l2;
    let k = rr.signum() * rr * rr * x2;
    if z.signum() * a2 * z2 > k {
        return (x2 + z2).sqrt() * il2 - rb;
    }
    if y.signum() * a2 * y2 < k {
        return (x2 + y2).sqrt() * il2 - ra;
    }
    ((x2 * a2 * il2).sqrt() + y * rr) * il2 - ra
}

/// Unsigned distance from `p` to a triangle (after Inigo Quilez).
fn triangle_distance(p: &Vec3, [a, b, c]: &[Vec3; 3]) -> f64 {
    let (ba, pa) = (b - a, p - a);
    let (cb, pb) = (c - b, p - b);
    let (ac, pc) = (a - c, p - c);
    let n = ba.cross(&ac);
    let inside = ba.cross(&n).dot(&pa).signum()
        + cb.cross(&n).dot(&pb).signum()
        + ac.cross(&n).dot(&pc).signum()
        >= 2.0;
    let d2 = if inside {
        n.dot(&pa).powi(2) / n.norm_squared()
    } else {
        let edge = |e: Vec3, q: Vec3| {
            (e * (e.dot(&q) / e.norm_squared()).clamp(0.0, 1.0) - q).norm_squared()
        };
        edge(ba, pa).min(edge(cb, pb)).min(edge(ac, pc))
    };
    d2.sqrt()
}

/// Polynomial smooth minimum with blend radius `k` (C¹).
fn smooth_min(a: f64, b: f64, k: f64) -> f64 {
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Primitive {
    shape: Shape,
    part: BodyPart,
    /// Blend radius with everything added before it.
    blend: f64,
}

/// The implicit quadruped.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    primitives: Vec<Primitive>,
}

impl Body {
    /// The quadruped's shape around `skeleton` (see [`Skeleton::quadruped`]).
    pub fn quadruped(skeleton: &Skeleton) -> Body {
        let at = |name: &str| skeleton.joint(name).position;
        let mut prims = Vec::new();
        let mut add = |shape, part, blend| prims.push(Primitive { shape, part, blend });
        let ellipsoid = |c: [f64; 3], r: [f64; 3]| Shape::Ellipsoid {
            center: Vec3::from(c),
            radii: Vec3::from(r),
        };
        let cone = |a: Vec3, b: Vec3, [ra, rb]: [f64; 2]| Shape::RoundCone { a, b, ra, rb };

        // Torso: ribcage, waist and haunches.
        add(
            ellipsoid([0.0, 0.67, 0.12], [0.15, 0.17, 0.22]),
            BodyPart::Torso,
            0.0,
        );
        add(
            ellipsoid([0.0, 0.67, -0.08], [0.135, 0.145, 0.30]),
            BodyPart::Torso,
            0.1,
        );
        add(
            ellipsoid([0.0, 0.67, -0.28], [0.145, 0.15, 0.17]),
            BodyPart::Torso,
            0.1,
        );

        // Neck, skull, muzzle and ears.
        // The neck ends under the back of the skull, clear of the ears.
        let (neck_base, nape) = (Vec3::new(0.0, 0.70, 0.24), Vec3::new(0.0, 0.85, 0.43));
        add(cone(neck_base, nape, [0.10, 0.07]), BodyPart::Neck, 0.06);
        add(
            ellipsoid([0.0, 0.92, 0.48], [0.10, 0.09, 0.11]),
            BodyPart::Head,
            0.05,
        );
        add(
            ellipsoid([0.0, 0.87, 0.59], [0.06, 0.05, 0.065]),
            BodyPart::Head,
            0.04,
        );
        for (side, part) in [
            (Side::Left, BodyPart::LeftEar),
            (Side::Right, BodyPart::RightEar),
        ] {
            let x = side.sign();
            let corners = [
                Vec3::new(0.03 * x, 0.97, 0.51),
                Vec3::new(0.085 * x, 0.955, 0.50),
                Vec3::new(0.075 * x, 1.07, 0.48),
            ];
            add(
                Shape::RoundTriangle {
                    corners,
                    radius: radius::EAR,
                },
                part,
                0.015,
            );
        }

        // Tail: one round cone per tail bone.
        for k in 0..4 {
            let j = skeleton.joint(&format!("tail{}", k + 1));
            let r = [radius::TAIL[k], radius::TAIL[k + 1]];
            add(
                cone(j.position, j.tip, r),
                BodyPart::Tail,
                if k == 0 { 0.05 } else { 0.01 },
            );
        }

        // Legs: upper and lower segments, metacarpus/metatarsus, paw.
        for side in Side::BOTH {
            let s = side.suffix();
            for (front, part) in [
                (true, BodyPart::front_leg(side)),
                (false, BodyPart::hind_leg(side)),
            ] {
                let names: [String; 4] = if front {
                    ["shoulder", "elbow", "wrist", "front_paw"].map(|n| format!("{n}_{s}"))
                } else {
                    ["hip", "knee", "ankle", "hind_paw"].map(|n| format!("{n}_{s}"))
                };
                let [upper, lower] = if front {
                    [radius::UPPER_ARM, radius::FOREARM]
                } else {
                    [radius::THIGH, radius::SHIN]
                };
                let [root, mid, low, paw] = names.clone().map(|n| at(&n));
                add(cone(root, mid, upper), part, 0.05);
                add(cone(mid, low, lower), part, 0.03);
                add(cone(low, paw, [lower[1], lower[1] - 0.004]), part, 0.02);
                let toe = skeleton.joint(&names[3]).tip;
                let center = Vec3::new(paw.x, 0.045, 0.5 * (paw.z + toe.z));
                add(
                    Shape::Ellipsoid {
                        center,
                        radii: Vec3::new(0.055, 0.042, 0.072),
                    },
                    part,
                    0.03,
                );
            }
        }
        Body { primitives: prims }
    }

    /// The implicit function: negative inside, about a signed distance.
    pub fn field(&self, p: &Vec3) -> f64 {
        self.primitives.iter().fold(f64::INFINITY, |acc, prim| {
            let d = prim.shape.distance(p);
            if acc.is_infinite() {
                d
            } else {
                smooth_min(acc, d, prim.blend)
            }
        })
    }

    /// The body part whose primitive is nearest to `p`.
    pub fn part_at(&self, p: &Vec3) -> BodyPart {
        self.primitives
            .iter()
            .map(|prim| (prim.shape.distance(p), prim.part))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, part)| part)
            .expect("a body has primitives")
    }

    /// A box containing the whole shape.
    pub fn bounds(&self) -> Aabb {
        self.primitives
            .iter()
            .map(|p| p.shape.bounds())
            .reduce(|x, y| Aabb {
                min: x.min.inf(&y.min),
                max: x.max.sup(&y.max),
            })
            .expect("a body has primitives")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_exact_for_simple_cases() {
        let (a, b) = (Vec3::zeros(), Vec3::new(0.0, 0.0, 1.0));
        // Cylinder-like cone side, caps, and interior.
        assert!((round_cone(&Vec3::new(0.5, 0.0, 0.5), &a, &b, 0.2, 0.2) - 0.3).abs() < 1e-12);
        assert!((round_cone(&Vec3::new(0.0, 0.0, 1.5), &a, &b, 0.2, 0.1) - 0.4).abs() < 1e-12);
        assert!((round_cone(&Vec3::new(0.0, 0.0, -0.5), &a, &b, 0.2, 0.1) - 0.3).abs() < 1e-12);
        assert!(round_cone(&Vec3::new(0.05, 0.0, 0.5), &a, &b, 0.2, 0.1) < 0.0);
        let tri = [Vec3::zeros(), Vec3::x(), Vec3::y()];
        assert!((triangle_distance(&Vec3::new(0.2, 0.2, 0.3), &tri) - 0.3).abs() < 1e-12);
        assert!((triangle_distance(&Vec3::new(-1.0, 0.5, 0.0), &tri) - 1.0).abs() < 1e-12);
        let e = Shape::Ellipsoid {
            center: Vec3::zeros(),
            radii: Vec3::new(1.0, 2.0, 3.0),
        };
        assert!(e.distance(&Vec3::new(0.0, 2.0, 0.0)).abs() < 1e-12);
        assert!(e.distance(&Vec3::zeros()) < 0.0);
    }

    #[test]
    fn smooth_min_blends_only_within_its_radius() {
        assert_eq!(smooth_min(0.0, 1.0, 0.5), 0.0);
        assert!(smooth_min(0.1, 0.1, 0.5) < 0.1);
    }

    #[test]
    fn parts_sit_where_the_skeleton_says() {
        let s = Skeleton::quadruped();
        let body = Body::quadruped(&s);
        let mid = |a: &str, b: &str| (s.joint(a).position + s.joint(b).position) * 0.5;
        assert_eq!(
            body.part_at(&mid("knee_l", "ankle_l")),
            BodyPart::HindLeftLeg
        );
        assert_eq!(
            body.part_at(&mid("elbow_r", "wrist_r")),
            BodyPart::FrontRightLeg
        );
        assert_eq!(body.part_at(&mid("tail2", "tail3")), BodyPart::Tail);
        assert_eq!(body.part_at(&Vec3::new(0.0, 0.92, 0.48)), BodyPart::Head);
        assert!(body.field(&mid("spine", "chest")) < 0.0);
        assert!(
            body.field(&Vec3::new(0.0, 0.3, 0.0)) > 0.0,
            "air under the belly"
        );
    }
}
