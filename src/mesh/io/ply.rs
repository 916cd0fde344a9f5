//! PLY reader (ASCII, binary little and big endian) on `ply-rs-bw`: the
//! `vertex` element's scalar `x`, `y`, `z` (any numeric type) and the `face`
//! element's `vertex_indices` (or `vertex_index`) integer list. Other
//! elements and properties are skipped.

use super::{fan, MeshErrorKind};
use crate::mesh::{SurfaceMesh, Vec3};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

const COORDINATES: [&str; 3] = ["x", "y", "z"];
const INDEX_LISTS: [&str; 2] = ["vertex_indices", "vertex_index"];

/// A `vertex` element: its coordinates.
#[derive(Default)]
struct PlyVertex([f64; 3]);

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let Some(axis) = COORDINATES.iter().position(|&c| c == name) else {
            return PropertyAccessResult::Ignored;
        };
        self.0[axis] = match property {
            Property::Char(v) => v.into(),
            Property::UChar(v) => v.into(),
            Property::Short(v) => v.into(),
            Property::UShort(v) => v.into(),
            Property::Int(v) => v.into(),
            Property::UInt(v) => v.into(),
            Property::Float(v) => v.into(),
            Property::Double(v) => v,
            _ => return PropertyAccessResult::UnsupportedType,
        };
        PropertyAccessResult::Set
    }
}

/// A `face` element: its corners, or `None` when an index is negative.
struct PlyFace(Option<Vec<u32>>);

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        PlyFace(Some(Vec::new()))
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if !INDEX_LISTS.contains(&name) {
            return PropertyAccessResult::Ignored;
        }
        self.0 = property.to_u32_list();
        PropertyAccessResult::Set
    }
}

/// Any other element: nothing is kept.
struct Skipped;

impl PropertyAccess for Skipped {
    fn new() -> Self {
        Skipped
    }
}

fn is_integer(t: &ScalarType) -> bool {
    !matches!(t, ScalarType::Float | ScalarType::Double)
}

pub(super) fn parse(bytes: &[u8]) -> Result<SurfaceMesh, MeshErrorKind> {
    let invalid =
        |e: ply_rs_bw::parser::ParseError| MeshErrorKind::malformed(format!("invalid PLY: {e}"));
    let mut reader = Reader::new(bytes);
    let header = Parser::<Skipped>::new()
        .read_header(&mut reader)
        .map_err(invalid)?;
    let mut positions = Vec::new();
    let mut faces = Vec::new();
    for (name, element) in &header.elements {
        match name.as_str() {
            "vertex" => {
                check_vertex_element(element)?;
                positions = Parser::<PlyVertex>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(invalid)?
                    .into_iter()
                    .map(|v| Vec3::from(v.0))
                    .collect();
            }
            "face" => {
                check_face_element(element)?;
                let records = Parser::<PlyFace>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(invalid)?;
                for (f, PlyFace(corners)) in records.into_iter().enumerate() {
                    let corners = corners.ok_or_else(|| {
                        MeshErrorKind::malformed(format!(
                            "PLY face {f} has a negative vertex index"
                        ))
                    })?;
                    if corners.len() < 3 {
                        return Err(MeshErrorKind::malformed(format!(
                            "PLY face {f} has {} vertices; a face needs at least 3",
                            corners.len()
                        )));
                    }
                    fan(&corners, &mut faces);
                }
            }
            // In binary, an element without properties takes no bytes: there is
            // nothing to skip, however many records it declares (reading them
            // one by one would loop up to `count` times on no input).
            _ if element.properties.is_empty() && header.encoding != Encoding::Ascii => {}
            _ => {
                Parser::<Skipped>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(invalid)?;
            }
        }
    }
    Ok(SurfaceMesh::new(positions, faces))
}

fn check_vertex_element(element: &ElementDef) -> Result<(), MeshErrorKind> {
    for axis in COORDINATES {
        match element.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(_)) => {}
            Some(PropertyType::List(..)) => {
                return Err(MeshErrorKind::malformed(format!(
                    "PLY vertex property {axis} is a list, expected a number"
                )))
            }
            None => {
                return Err(MeshErrorKind::malformed(format!(
                    "PLY vertex element has no property {axis}"
                )))
            }
        }
    }
    Ok(())
}

fn check_face_element(element: &ElementDef) -> Result<(), MeshErrorKind> {
    let list = INDEX_LISTS
        .iter()
        .find_map(|name| element.properties.get(*name))
        .ok_or_else(|| {
            MeshErrorKind::malformed(
                "PLY face element has no vertex_indices (or vertex_index) list",
            )
        })?;
    match &list.data_type {
        PropertyType::List(_, t) if is_integer(t) => Ok(()),
        _ => Err(MeshErrorKind::malformed(format!(
            "PLY face property {} must be a list of integers",
            list.name
        ))),
    }
}
