//! Wavefront OBJ reader: `v` and `f` statements only.
//!
//! Hand-written rather than `tobj`: without `single_index`, tobj still
//! renumbers positions per object/group in order of first use (dropping
//! unused ones and duplicating vertices shared by two groups), which breaks
//! "vertex `i` is the file's `i`-th `v`".

use super::{fan, MeshErrorKind};
use crate::mesh::{SurfaceMesh, Vec3};

/// Statement keywords that can start an OBJ file (for format sniffing).
pub(super) fn is_keyword(word: &str) -> bool {
    matches!(
        word,
        "v" | "vt" | "vn" | "vp" | "f" | "l" | "p" | "o" | "g" | "s" | "mtllib" | "usemtl"
    )
}

/// Parses OBJ text: positions from `v` (extra `w` or colour values are
/// ignored), faces from `f` (only the position part of `v/vt/vn`, negative
/// indices relative to the positions so far, polygons fanned). Every other
/// statement is ignored. `\` continues a statement on the next line.
pub(super) fn parse(bytes: &[u8]) -> Result<SurfaceMesh, MeshErrorKind> {
    let text = String::from_utf8_lossy(bytes);
    let mut positions = Vec::new();
    let mut faces = Vec::new();
    let mut corners = Vec::new();
    let mut statement = String::new();
    let mut start_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or_default();
        if statement.is_empty() {
            start_line = i + 1;
        }
        if let Some(head) = content.strip_suffix('\\') {
            statement.push_str(head);
            statement.push(' ');
            continue;
        }
        statement.push_str(content);
        let mut words = statement.split_whitespace();
        match words.next() {
            Some("v") => positions.push(parse_position(words, start_line)?),
            Some("f") => {
                corners.clear();
                for word in words {
                    corners.push(parse_corner(word, positions.len(), start_line)?);
                }
                if corners.len() < 3 {
                    return Err(MeshErrorKind::at_line(
                        start_line,
                        format!("a face needs at least 3 vertices, found {}", corners.len()),
                    ));
                }
                fan(&corners, &mut faces);
            }
            _ => {}
        }
        statement.clear();
    }
    Ok(SurfaceMesh::new(positions, faces))
}

/// Three coordinates from `words`, errors naming `line`.
pub(super) fn parse_position<'a>(
    mut words: impl Iterator<Item = &'a str>,
    line: usize,
) -> Result<Vec3, MeshErrorKind> {
    let mut xyz = [0.0; 3];
    for x in &mut xyz {
        let word = words
            .next()
            .ok_or_else(|| MeshErrorKind::at_line(line, "a vertex needs 3 coordinates"))?;
        *x = word
            .parse()
            .map_err(|_| MeshErrorKind::at_line(line, format!("{word:?} is not a number")))?;
    }
    Ok(Vec3::from(xyz))
}

/// The 0-based position index of a face corner `v`, `v/vt`, `v//vn` or `v/vt/vn`.
fn parse_corner(word: &str, defined: usize, line: usize) -> Result<u32, MeshErrorKind> {
    let bad = |why: &str| MeshErrorKind::at_line(line, format!("face vertex {word:?} {why}"));
    let v = word.split('/').next().unwrap_or_default();
    let index: i64 = v.parse().map_err(|_| bad("is not an integer"))?;
    let zero_based = match index {
        0 => return Err(bad("is 0 (OBJ indices start at 1)")),
        i if i > 0 => i - 1,
        i => defined as i64 + i,
    };
    if zero_based < 0 {
        return Err(bad(&format!(
            "points before the first vertex ({defined} defined so far)"
        )));
    }
    u32::try_from(zero_based).map_err(|_| bad("is too large"))
}
