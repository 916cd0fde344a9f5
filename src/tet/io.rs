//! Reading a user-supplied tet mesh: TetGen `.node` + `.ele`, or JSON
//! `{"vertices": [[x,y,z],…], "tets": [[a,b,c,d],…]}` (the `tetmesh.json`
//! that `fauna prepare` writes).

use super::TetMesh;
use crate::mesh::Vec3;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum TetIoError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
}

/// Reads `path`: `.json`, or `.node`/`.ele` (the other file of the pair is
/// found beside it).
pub fn read_tet_mesh(path: &Path) -> Result<TetMesh, TetIoError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let mesh = match ext.as_str() {
        "json" => {
            let text = read(path)?;
            serde_json::from_str::<TetMesh>(&text).map_err(|e| parse(path, e.to_string()))?
        }
        "node" | "ele" => {
            let (node, ele) = (path.with_extension("node"), path.with_extension("ele"));
            let (vertices, ids) = parse_node(&node, &read(&node)?)?;
            let tets = parse_ele(&ele, &read(&ele)?, &ids)?;
            TetMesh { vertices, tets }
        }
        _ => {
            return Err(parse(
                path,
                "unknown tet mesh format: expected .json, .node or .ele".into(),
            ))
        }
    };
    check(path, mesh)
}

fn read(path: &Path) -> Result<String, TetIoError> {
    std::fs::read_to_string(path).map_err(|source| TetIoError::Io {
        path: path.to_owned(),
        source,
    })
}

fn parse(path: &Path, message: String) -> TetIoError {
    TetIoError::Parse {
        path: path.to_owned(),
        message,
    }
}

/// Finite coordinates, tet indices in range, non-degenerate tets, then
/// positive orientation.
fn check(path: &Path, mut mesh: TetMesh) -> Result<TetMesh, TetIoError> {
    if mesh.tets.is_empty() {
        return Err(parse(path, "the tet mesh has no tets".into()));
    }
    if let Some(i) = mesh
        .vertices
        .iter()
        .position(|v| !v.iter().all(|c| c.is_finite()))
    {
        return Err(parse(
            path,
            format!("vertex {i} has a non-finite coordinate"),
        ));
    }
    let n = mesh.vertices.len() as u32;
    for (j, t) in mesh.tets.iter().enumerate() {
        if let Some(&v) = t.iter().find(|&&v| v >= n) {
            return Err(parse(
                path,
                format!("tet {j} references vertex {v} but there are {n} vertices"),
            ));
        }
    }
    mesh.orient_positive();
    if let Some(j) = (0..mesh.tets.len()).find(|&j| mesh.volume(j) <= 0.0) {
        return Err(parse(path, format!("tet {j} is degenerate (zero volume)")));
    }
    Ok(mesh)
}

/// Data lines of a TetGen file: without comments and blank lines.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.split('#').next().unwrap_or("");
        let fields: Vec<&str> = line.split_whitespace().collect();
        (!fields.is_empty()).then_some((i + 1, fields))
    })
}

fn number<T: std::str::FromStr>(path: &Path, line: usize, field: &str) -> Result<T, TetIoError> {
    field.parse().map_err(|_| {
        parse(
            path,
            format!("line {line}: cannot read '{field}' as a number"),
        )
    })
}

/// `.node`: header `<count> 3 <attrs> <markers>`, then `<id> x y z …`.
/// Returns the vertices and their ids (TetGen numbers from 0 or 1).
fn parse_node(path: &Path, text: &str) -> Result<(Vec<Vec3>, Vec<i64>), TetIoError> {
    let mut lines = data_lines(text);
    let (line, header) = lines
        .next()
        .ok_or_else(|| parse(path, "empty file".into()))?;
    let count: usize = number(path, line, header[0])?;
    if header.get(1).is_some_and(|d| *d != "3") {
        return Err(parse(path, format!("line {line}: dimension must be 3")));
    }
    let mut vertices = Vec::with_capacity(count);
    let mut ids = Vec::with_capacity(count);
    for (line, f) in lines.take(count) {
        if f.len() < 4 {
            return Err(parse(path, format!("line {line}: expected '<id> x y z'")));
        }
        ids.push(number(path, line, f[0])?);
        vertices.push(Vec3::new(
            number(path, line, f[1])?,
            number(path, line, f[2])?,
            number(path, line, f[3])?,
        ));
    }
    if vertices.len() != count {
        return Err(parse(
            path,
            format!(
                "header announces {count} vertices, found {}",
                vertices.len()
            ),
        ));
    }
    Ok((vertices, ids))
}

/// `.ele`: header `<count> 4 <attrs>`, then `<id> a b c d …` (vertex ids as in `.node`).
fn parse_ele(path: &Path, text: &str, ids: &[i64]) -> Result<Vec<[u32; 4]>, TetIoError> {
    let mut lines = data_lines(text);
    let (line, header) = lines
        .next()
        .ok_or_else(|| parse(path, "empty file".into()))?;
    let count: usize = number(path, line, header[0])?;
    if header.get(1).is_some_and(|k| *k != "4") {
        return Err(parse(
            path,
            format!("line {line}: only 4-node tets are supported"),
        ));
    }
    let first = ids.first().copied().unwrap_or(0);
    let mut tets = Vec::with_capacity(count);
    for (line, f) in lines.take(count) {
        if f.len() < 5 {
            return Err(parse(path, format!("line {line}: expected '<id> a b c d'")));
        }
        let mut tet = [0u32; 4];
        for k in 0..4 {
            let id: i64 = number(path, line, f[k + 1])?;
            let index = id - first;
            if index < 0 || index as usize >= ids.len() {
                return Err(parse(
                    path,
                    format!("line {line}: vertex {id} is not in the .node file"),
                ));
            }
            tet[k] = index as u32;
        }
        tets.push(tet);
    }
    if tets.len() != count {
        return Err(parse(
            path,
            format!("header announces {count} tets, found {}", tets.len()),
        ));
    }
    Ok(tets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_tetgen_pair_numbered_from_one_and_fixes_orientation() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("m.node"),
            "# a tet\n4 3 0 0\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("m.ele"), "1 4 0\n1 1 3 2 4\n").unwrap();
        let m = read_tet_mesh(&dir.path().join("m.ele")).unwrap();
        assert_eq!(m.vertices.len(), 4);
        assert!(m.volume(0) > 0.0);
    }

    #[test]
    fn json_errors_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.json");
        std::fs::write(
            &path,
            r#"{"vertices":[[0,0,0],[1,0,0],[0,1,0]],"tets":[[0,1,2,3]]}"#,
        )
        .unwrap();
        let err = read_tet_mesh(&path).unwrap_err().to_string();
        assert!(err.contains("tet 0 references vertex 3"), "{err}");
        std::fs::write(
            &path,
            r#"{"vertices":[[0,0,0],[1,0,0],[0,1,0],[1,1,0]],"tets":[[0,1,2,3]]}"#,
        )
        .unwrap();
        assert!(read_tet_mesh(&path)
            .unwrap_err()
            .to_string()
            .contains("degenerate"));
        std::fs::write(&path, "not json").unwrap();
        assert!(read_tet_mesh(&path)
            .unwrap_err()
            .to_string()
            .contains("t.json"));
    }
}
