//! OFF reader (ASCII): an `OFF` header (or a variant such as `COFF`, `NOFF`),
//! a `vertices faces [edges]` counts line, one vertex per line, then one
//! face per line as `n i1 … in`. Columns after the coordinates or the indices
//! (normals, colours) are ignored, and so are `#` comments and blank lines.

use super::obj::parse_position;
use super::{fan, MeshErrorKind};
use crate::mesh::SurfaceMesh;

/// An OFF header keyword: `OFF` with optional `ST`, `C`, `N` prefixes. The
/// 4D (`4OFF`) and n-dimensional (`nOFF`) variants are not accepted.
pub(super) fn is_header(word: &str) -> bool {
    word.strip_suffix("OFF")
        .is_some_and(|prefix| prefix.chars().all(|c| matches!(c, 'S' | 'T' | 'C' | 'N')))
}

pub(super) fn parse(bytes: &[u8]) -> Result<SurfaceMesh, MeshErrorKind> {
    let text = String::from_utf8_lossy(bytes);
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or_default()))
        .filter(|(_, l)| !l.trim().is_empty());

    let (line, header) = lines
        .next()
        .ok_or_else(|| MeshErrorKind::malformed("empty OFF file"))?;
    let mut words = header.split_whitespace();
    let (mut count_line, mut counts): (usize, Vec<&str>) = match words.next() {
        Some(w) if is_header(w) => (line, words.collect()),
        _ => {
            return Err(MeshErrorKind::at_line(
                line,
                "expected the OFF header (OFF, COFF, NOFF, …)",
            ))
        }
    };
    if counts.first() == Some(&"BINARY") {
        return Err(MeshErrorKind::Unsupported("binary OFF".into()));
    }
    if counts.is_empty() {
        let (line, l) = lines
            .next()
            .ok_or_else(|| MeshErrorKind::malformed("the OFF counts line is missing"))?;
        count_line = line;
        counts = l.split_whitespace().collect();
    }
    let count = |i: usize| -> Result<usize, MeshErrorKind> {
        counts.get(i).and_then(|w| w.parse().ok()).ok_or_else(|| {
            MeshErrorKind::at_line(count_line, "expected counts: vertices faces [edges]")
        })
    };
    let (vertex_count, face_count) = (count(0)?, count(1)?);
    // Counts come from the file: never reserve more than it can hold.
    let plausible = bytes.len() / 4;

    let mut positions = Vec::with_capacity(vertex_count.min(plausible));
    for v in 0..vertex_count {
        let (line, l) = lines.next().ok_or_else(|| {
            MeshErrorKind::malformed(format!(
                "the header declares {vertex_count} vertices but the file ends after {v}"
            ))
        })?;
        positions.push(parse_position(l.split_whitespace(), line)?);
    }

    let mut faces = Vec::with_capacity(face_count.min(plausible));
    let mut corners = Vec::new();
    for f in 0..face_count {
        let (line, l) = lines.next().ok_or_else(|| {
            MeshErrorKind::malformed(format!(
                "the header declares {face_count} faces but the file ends after {f}"
            ))
        })?;
        let bad = |why: String| MeshErrorKind::at_line(line, why);
        let mut words = l.split_whitespace();
        let n: usize = words
            .next()
            .and_then(|w| w.parse().ok())
            .ok_or_else(|| bad("expected the face's vertex count".into()))?;
        if n < 3 {
            return Err(bad(format!("a face needs at least 3 vertices, found {n}")));
        }
        corners.clear();
        for _ in 0..n {
            let word = words
                .next()
                .ok_or_else(|| bad(format!("the face declares {n} vertices but lists fewer")))?;
            corners.push(
                word.parse()
                    .map_err(|_| bad(format!("{word:?} is not a vertex index")))?,
            );
        }
        fan(&corners, &mut faces);
    }
    if let Some((line, _)) = lines.next() {
        return Err(MeshErrorKind::at_line(
            line,
            format!(
                "unexpected data after the {vertex_count} vertices and {face_count} faces the header declares"
            ),
        ));
    }
    Ok(SurfaceMesh::new(positions, faces))
}
