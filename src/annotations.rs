//! `annotations.json` (docs/design.md §2): per image, clicks that tie template
//! surface points to pixels (origin top-left, y down).

use crate::camera::MIN_POINTS;
use crate::mesh::{SurfaceMesh, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::fmt;
use std::path::{Path, PathBuf};

/// The only format version this crate reads and writes.
pub const VERSION: u32 = 1;
/// An image needs at least as many clicks as a camera fit needs points.
pub const MIN_CLICKS: usize = MIN_POINTS;
/// How far barycentric coordinates may sum away from 1.
const BARY_TOLERANCE: f64 = 1e-6;

/// A whole `annotations.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Annotations {
    #[serde(deserialize_with = "crate::whole::number")]
    pub version: u32,
    pub images: Vec<AnnotatedImage>,
}

/// The clicks on one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnnotatedImage {
    pub id: String,
    #[serde(
        default,
        deserialize_with = "crate::whole::option",
        skip_serializing_if = "Option::is_none"
    )]
    pub width: Option<u32>,
    #[serde(
        default,
        deserialize_with = "crate::whole::option",
        skip_serializing_if = "Option::is_none"
    )]
    pub height: Option<u32>,
    pub clicks: Vec<Click>,
}

/// A template surface point seen at pixel (`x`, `y`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawClick", into = "RawClick")]
pub struct Click {
    pub target: ClickTarget,
    pub x: f64,
    pub y: f64,
}

/// Which template surface point a click names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClickTarget {
    /// A template vertex (0-based): `{"vertex": i}`.
    Vertex(u32),
    /// A point of a template face (0-based): `{"face": f, "bary": [a, b, c]}`.
    Face { face: u32, bary: [f64; 3] },
}

impl ClickTarget {
    /// The named point on `mesh`; the target must be in range (see
    /// [`Annotations::validate`]).
    pub fn surface_point(&self, mesh: &SurfaceMesh) -> Vec3 {
        match *self {
            ClickTarget::Vertex(v) => mesh.positions[v as usize],
            ClickTarget::Face { face, bary } => mesh.surface_point(face as usize, bary),
        }
    }
}

/// The JSON shape of a click: exactly one of `vertex` or `face` + `bary`.
#[derive(Serialize, Deserialize)]
struct RawClick {
    #[serde(
        default,
        deserialize_with = "crate::whole::option",
        skip_serializing_if = "Option::is_none"
    )]
    vertex: Option<u32>,
    #[serde(
        default,
        deserialize_with = "crate::whole::option",
        skip_serializing_if = "Option::is_none"
    )]
    face: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    bary: Option<[f64; 3]>,
    x: f64,
    y: f64,
}

impl TryFrom<RawClick> for Click {
    type Error = String;

    fn try_from(raw: RawClick) -> Result<Click, String> {
        let target = match (raw.vertex, raw.face, raw.bary) {
            (Some(v), None, None) => ClickTarget::Vertex(v),
            (None, Some(face), Some(bary)) => ClickTarget::Face { face, bary },
            (None, Some(_), None) => return Err("a face click needs \"bary\"".into()),
            _ => return Err("a click names either \"vertex\" or \"face\" with \"bary\"".into()),
        };
        Ok(Click {
            target,
            x: raw.x,
            y: raw.y,
        })
    }
}

impl From<Click> for RawClick {
    fn from(c: Click) -> RawClick {
        let (vertex, face, bary) = match c.target {
            ClickTarget::Vertex(v) => (Some(v), None, None),
            ClickTarget::Face { face, bary } => (None, Some(face), Some(bary)),
        };
        RawClick {
            vertex,
            face,
            bary,
            x: c.x,
            y: c.y,
        }
    }
}

/// Why an `annotations.json` could not be read (a malformed request, as
/// opposed to the semantic [`AnnotationIssue`]s).
#[derive(Debug, thiserror::Error)]
pub enum AnnotationsError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("malformed annotations.json: {0}")]
    Json(#[from] serde_json::Error),
    #[error("unsupported annotations version {0} (expected {VERSION})")]
    Version(u32),
}

/// One problem found by [`Annotations::validate`], naming the image and,
/// when it is about one click, the click's index in that image.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AnnotationIssue {
    pub image: String,
    pub click: Option<usize>,
    pub message: String,
}

impl fmt::Display for AnnotationIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.click {
            Some(k) => write!(f, "image {:?}, click {k}: {}", self.image, self.message),
            None => write!(f, "image {:?}: {}", self.image, self.message),
        }
    }
}

impl Annotations {
    /// Parses `annotations.json` text.
    pub fn from_json(text: &str) -> Result<Annotations, AnnotationsError> {
        let a: Annotations = serde_json::from_str(text)?;
        if a.version != VERSION {
            return Err(AnnotationsError::Version(a.version));
        }
        Ok(a)
    }

    /// Reads and parses an `annotations.json` file.
    pub fn load(path: &Path) -> Result<Annotations, AnnotationsError> {
        let text = std::fs::read_to_string(path).map_err(|source| AnnotationsError::Io {
            path: path.to_owned(),
            source,
        })?;
        Annotations::from_json(&text)
    }

    /// Checks the clicks against `template`: unique image ids, at least
    /// [`MIN_CLICKS`] clicks per image, vertex and face ids in range,
    /// barycentric coordinates finite and summing to 1, pixels finite and,
    /// when the image size is given, inside the image. Returns every issue.
    pub fn validate(&self, template: &SurfaceMesh) -> Result<(), Vec<AnnotationIssue>> {
        let mut issues = Vec::new();
        let mut seen = HashSet::new();
        for image in &self.images {
            let mut issue = |click: Option<usize>, message: String| {
                issues.push(AnnotationIssue {
                    image: image.id.clone(),
                    click,
                    message,
                })
            };
            if !seen.insert(image.id.as_str()) {
                issue(None, "duplicate image id".into());
            }
            if let Some(problem) = id_problem(&image.id) {
                issue(None, problem);
            }
            if image.clicks.len() < MIN_CLICKS {
                issue(
                    None,
                    format!(
                        "{} clicks, at least {MIN_CLICKS} are needed",
                        image.clicks.len()
                    ),
                );
            }
            for (k, click) in image.clicks.iter().enumerate() {
                for message in click_problems(click, image, template) {
                    issue(Some(k), message);
                }
            }
        }
        if issues.is_empty() {
            Ok(())
        } else {
            Err(issues)
        }
    }
}

/// Why `id` cannot name an image's output files (`<id>.glb`, …), if it
/// cannot: an id is 1 to 200 characters, without path separators or control
/// characters, so that no fit writes outside its output directory.
fn id_problem(id: &str) -> Option<String> {
    if id.is_empty() || id.chars().count() > 200 {
        Some("the id must be 1 to 200 characters".into())
    } else if id.contains(['/', '\\'])
        || id.chars().any(char::is_control)
        || id == "."
        || id == ".."
    {
        Some(
            "the id names the image's output files: no `/`, `\\`, control characters, `.` or `..`"
                .into(),
        )
    } else {
        None
    }
}

fn click_problems(click: &Click, image: &AnnotatedImage, template: &SurfaceMesh) -> Vec<String> {
    let mut problems = Vec::new();
    match click.target {
        ClickTarget::Vertex(v) if v as usize >= template.positions.len() => problems.push(format!(
            "vertex {v} out of range (template has {} vertices)",
            template.positions.len()
        )),
        ClickTarget::Face { face, .. } if face as usize >= template.faces.len() => {
            problems.push(format!(
                "face {face} out of range (template has {} faces)",
                template.faces.len()
            ))
        }
        ClickTarget::Face { bary, .. } if bary.iter().any(|b| !b.is_finite()) => {
            problems.push("bary is not finite".into())
        }
        ClickTarget::Face { bary, .. }
            if (bary.iter().sum::<f64>() - 1.0).abs() > BARY_TOLERANCE =>
        {
            problems.push(format!("bary sums to {}, not 1", bary.iter().sum::<f64>()))
        }
        ClickTarget::Face { face, bary } if bary.iter().any(|&b| b < -BARY_TOLERANCE) => problems
            .push(format!(
                "bary {bary:?} has a negative weight: the point lies outside face {face}"
            )),
        _ => {}
    }
    if !click.x.is_finite() || !click.y.is_finite() {
        problems.push("pixel is not finite".into());
    } else {
        let outside = |v: f64, size: Option<u32>| size.is_some_and(|s| v < 0.0 || v > s as f64);
        if outside(click.x, image.width) || outside(click.y, image.height) {
            problems.push(format!(
                "pixel ({}, {}) is outside the image",
                click.x, click.y
            ));
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"{
      "version": 1,
      "images": [
        {
          "id": "cat-jumping",
          "width": 640, "height": 480,
          "clicks": [
            {"vertex": 1234, "x": 312.5, "y": 201.0},
            {"face": 55, "bary": [0.2, 0.3, 0.5], "x": 100.0, "y": 50.0}
          ]
        }
      ]
    }"#;

    fn tetrahedron() -> SurfaceMesh {
        SurfaceMesh::new(
            vec![Vec3::zeros(), Vec3::x(), Vec3::y(), Vec3::z()],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
    }

    #[test]
    fn design_example_parses_and_round_trips_exactly() {
        let a = Annotations::from_json(EXAMPLE).unwrap();
        let clicks = &a.images[0].clicks;
        assert_eq!(clicks[0].target, ClickTarget::Vertex(1234));
        assert_eq!(
            clicks[1].target,
            ClickTarget::Face {
                face: 55,
                bary: [0.2, 0.3, 0.5]
            }
        );
        let original: serde_json::Value = serde_json::from_str(EXAMPLE).unwrap();
        assert_eq!(serde_json::to_value(&a).unwrap(), original);
    }

    #[test]
    fn malformed_clicks_and_versions_are_parse_errors() {
        let bad_click = EXAMPLE.replace(r#""vertex": 1234,"#, r#""vertex": 1, "face": 2,"#);
        assert!(matches!(
            Annotations::from_json(&bad_click),
            Err(AnnotationsError::Json(_))
        ));
        let no_bary = EXAMPLE.replace(r#""bary": [0.2, 0.3, 0.5], "#, "");
        assert!(Annotations::from_json(&no_bary).is_err());
        let v2 = EXAMPLE.replace(r#""version": 1"#, r#""version": 2"#);
        assert!(matches!(
            Annotations::from_json(&v2),
            Err(AnnotationsError::Version(2))
        ));
    }

    #[test]
    fn validation_names_image_and_click() {
        let mut a = Annotations::from_json(EXAMPLE).unwrap();
        let good = Click {
            target: ClickTarget::Face {
                face: 3,
                bary: [0.25, 0.25, 0.5],
            },
            x: 1.0,
            y: 2.0,
        };
        a.images[0].clicks.extend([good; 5]);
        a.images[0].clicks[3].target = ClickTarget::Face {
            face: 1,
            bary: [0.5, 0.5, 0.5],
        };
        a.images[0].clicks[4].y = 500.0;
        let mut short = a.images[0].clone();
        short.clicks.truncate(2);
        a.images.push(short);
        let issues = a.validate(&tetrahedron()).unwrap_err();
        let found: Vec<(&str, Option<usize>)> =
            issues.iter().map(|i| (i.image.as_str(), i.click)).collect();
        assert_eq!(
            found,
            [
                ("cat-jumping", Some(0)), // vertex 1234 out of range
                ("cat-jumping", Some(1)), // face 55 out of range
                ("cat-jumping", Some(3)), // bary sums to 1.5
                ("cat-jumping", Some(4)), // y outside 480
                ("cat-jumping", None),    // duplicate id
                ("cat-jumping", None),    // 2 clicks
                ("cat-jumping", Some(0)),
                ("cat-jumping", Some(1)),
            ]
        );
        assert!(issues[2].message.contains("1.5"), "{}", issues[2]);
        assert!(issues[5].message.contains("2 clicks"), "{}", issues[5]);
        a.images.pop();
        for c in &mut a.images[0].clicks[..5] {
            *c = good;
        }
        assert_eq!(a.validate(&tetrahedron()), Ok(()));
    }

    #[test]
    fn targets_name_surface_points() {
        let m = tetrahedron();
        assert_eq!(ClickTarget::Vertex(2).surface_point(&m), Vec3::y());
        let p = ClickTarget::Face {
            face: 3,
            bary: [0.5, 0.25, 0.25],
        }
        .surface_point(&m);
        assert!((p - Vec3::new(0.5, 0.25, 0.25)).norm() < 1e-15);
    }
}
