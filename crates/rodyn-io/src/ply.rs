//! PLY files: triangle meshes and point clouds (what MeshLab, Open3D and CloudCompare read).
//!
//! Writers emit `binary_little_endian 1.0` with `float x y z` vertices (optional `float nx ny nz`
//! normals and `uchar red green blue` colours) and `list uchar int vertex_indices` faces.
//! The reader takes ASCII and binary little-endian files with any extra vertex properties
//! (skipped), float or double coordinates, and polygon faces (fanned into triangles).

use crate::fsutil::write_atomic;
use crate::{IoError, Result};
use std::path::Path;

/// A mesh or point cloud held in memory (metres, world frame by rodyn's convention).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyMesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Per-vertex normals (empty or one per vertex).
    pub normals: Vec<[f32; 3]>,
    /// Per-vertex colours (empty or one per vertex).
    pub colors: Vec<[u8; 3]>,
    /// Triangles as vertex indices (empty for a point cloud).
    pub faces: Vec<[u32; 3]>,
}

impl PlyMesh {
    /// Checks that the optional attributes match the vertex count and faces index vertices.
    fn validate(&self, path: &Path) -> Result<()> {
        let n = self.vertices.len();
        let bad = |m: String| Err(IoError::Config { path: path.to_path_buf(), message: m });
        if !self.normals.is_empty() && self.normals.len() != n {
            return bad(format!("{} normals for {n} vertices", self.normals.len()));
        }
        if !self.colors.is_empty() && self.colors.len() != n {
            return bad(format!("{} colours for {n} vertices", self.colors.len()));
        }
        if let Some(f) = self.faces.iter().find(|f| f.iter().any(|&i| i as usize >= n)) {
            return bad(format!("face {f:?} indexes past the {n} vertices"));
        }
        Ok(())
    }

    /// Writes the mesh as binary little-endian PLY (atomically).
    pub fn write(&self, path: &Path) -> Result<()> {
        self.validate(path)?;
        write_atomic(path, |w| {
            let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment written by rodyn\n");
            header += &format!(
                "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
                self.vertices.len()
            );
            if !self.normals.is_empty() {
                header += "property float nx\nproperty float ny\nproperty float nz\n";
            }
            if !self.colors.is_empty() {
                header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
            }
            if !self.faces.is_empty() {
                header += &format!("element face {}\nproperty list uchar int vertex_indices\n", self.faces.len());
            }
            header += "end_header\n";
            w.write_all(header.as_bytes())?;
            let mut buf = Vec::with_capacity(self.vertices.len() * 27 + self.faces.len() * 13);
            for (i, v) in self.vertices.iter().enumerate() {
                v.iter().for_each(|c| buf.extend_from_slice(&c.to_le_bytes()));
                if let Some(n) = self.normals.get(i) {
                    n.iter().for_each(|c| buf.extend_from_slice(&c.to_le_bytes()));
                }
                if let Some(c) = self.colors.get(i) {
                    buf.extend_from_slice(c);
                }
            }
            for f in &self.faces {
                buf.push(3);
                f.iter().for_each(|&i| buf.extend_from_slice(&(i as i32).to_le_bytes()));
            }
            w.write_all(&buf)
        })
    }

    /// Reads a PLY file (ASCII or binary little-endian).
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| IoError::read(path, e))?;
        parse(path, &bytes)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Self::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Self::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

#[derive(Debug)]
enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

#[derive(Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// Reads property values one at a time from either encoding.
enum Values<'a> {
    Ascii(std::str::SplitAsciiWhitespace<'a>),
    Binary(&'a [u8]),
}

impl Values<'_> {
    fn next(&mut self, t: Scalar) -> Option<f64> {
        match self {
            Values::Ascii(it) => it.next()?.parse().ok(),
            Values::Binary(b) => {
                let n = t.size();
                if b.len() < n {
                    return None;
                }
                let v = t.read_le(&b[..n]);
                *b = &b[n..];
                Some(v)
            }
        }
    }
}

fn parse(path: &Path, bytes: &[u8]) -> Result<PlyMesh> {
    let bad = |line: usize, m: &str| IoError::parse(path, line, m.to_string());
    let end = b"end_header";
    let header_end =
        bytes.windows(end.len()).position(|w| w == end).ok_or_else(|| bad(1, "no `end_header`: not a PLY file"))?;
    let body_start = bytes[header_end..]
        .iter()
        .position(|&c| c == b'\n')
        .map(|p| header_end + p + 1)
        .ok_or_else(|| bad(1, "header not terminated by a newline"))?;
    let header = std::str::from_utf8(&bytes[..header_end]).map_err(|_| bad(1, "header is not text"))?;
    let mut lines = header.lines().enumerate();
    if lines.next().map(|(_, l)| l.trim()) != Some("ply") {
        return Err(bad(1, "first line is not `ply`"));
    }
    let mut ascii = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines {
        let ln = i + 1;
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", "ascii", _] => ascii = Some(true),
            ["format", "binary_little_endian", _] => ascii = Some(false),
            ["format", f, ..] => {
                return Err(bad(ln, &format!("format `{f}` not supported (ascii, binary_little_endian)")))
            }
            ["element", name, count] => {
                let count = count.parse().map_err(|_| bad(ln, "element count is not a number"))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            ["property", "list", c, v, name] => {
                let (c, v) = (Scalar::parse(c), Scalar::parse(v));
                let (Some(c), Some(v)) = (c, v) else { return Err(bad(ln, "unknown list property type")) };
                let e = elements.last_mut().ok_or_else(|| bad(ln, "property before any element"))?;
                e.props.push(Property::List(name.to_string(), c, v));
            }
            ["property", ty, name] => {
                let ty = Scalar::parse(ty).ok_or_else(|| bad(ln, &format!("unknown property type `{ty}`")))?;
                let e = elements.last_mut().ok_or_else(|| bad(ln, "property before any element"))?;
                e.props.push(Property::Scalar(name.to_string(), ty));
            }
            _ => return Err(bad(ln, &format!("unexpected header line `{line}`"))),
        }
    }
    let ascii = ascii.ok_or_else(|| bad(2, "no `format` line"))?;
    let body = &bytes[body_start..];
    let mut values = if ascii {
        Values::Ascii(std::str::from_utf8(body).map_err(|_| bad(1, "ASCII body is not text"))?.split_ascii_whitespace())
    } else {
        Values::Binary(body)
    };
    let truncated =
        |what: &str| IoError::Image { path: path.to_path_buf(), message: format!("truncated or malformed {what}") };
    let malformed = |message: String| IoError::Image { path: path.to_path_buf(), message };
    let mut mesh = PlyMesh::default();
    for e in &elements {
        let pos = |n: &str| e.props.iter().position(|p| matches!(p, Property::Scalar(m, _) if m == n));
        let (xyz, nrm, rgb) = (
            [pos("x"), pos("y"), pos("z")],
            [pos("nx"), pos("ny"), pos("nz")],
            [pos("red"), pos("green"), pos("blue")],
        );
        if e.name == "vertex" && xyz.iter().any(Option::is_none) {
            return Err(bad(1, "vertex element lacks x, y or z"));
        }
        if e.props.is_empty() {
            // Nothing to read, however large the count (looping over it would hang on a count
            // such as 2^64 - 1).
            continue;
        }
        let mut row = vec![0.0f64; e.props.len()];
        // Every row reads at least one value (one byte or one token), so the loop ends at the
        // end of the body whatever the count says.
        for _ in 0..e.count {
            let mut face: Vec<u32> = Vec::new();
            for (k, p) in e.props.iter().enumerate() {
                match p {
                    Property::Scalar(_, t) => row[k] = values.next(*t).ok_or_else(|| truncated(&e.name))?,
                    Property::List(name, ct, vt) => {
                        let n = values.next(*ct).ok_or_else(|| truncated(&e.name))?;
                        let n = as_index(n).ok_or_else(|| {
                            malformed(format!("{} list `{name}` has length {n}; expected a count", e.name))
                        })?;
                        for _ in 0..n {
                            let v = values.next(*vt).ok_or_else(|| truncated(&e.name))?;
                            if e.name == "face" && (name == "vertex_indices" || name == "vertex_index") {
                                let i = as_index(v).and_then(|i| u32::try_from(i).ok()).ok_or_else(|| {
                                    malformed(format!("face vertex index {v}; expected a non-negative integer"))
                                })?;
                                face.push(i);
                            }
                        }
                    }
                }
            }
            if e.name == "vertex" {
                let get = |i: [Option<usize>; 3]| i.map(|k| k.map_or(0.0, |k| row[k]));
                mesh.vertices.push(get(xyz).map(|v| v as f32));
                if nrm.iter().all(Option::is_some) {
                    mesh.normals.push(get(nrm).map(|v| v as f32));
                }
                if rgb.iter().all(Option::is_some) {
                    mesh.colors.push(get(rgb).map(|v| v as u8));
                }
            } else if e.name == "face" {
                for k in 2..face.len() {
                    mesh.faces.push([face[0], face[k - 1], face[k]]);
                }
            }
        }
    }
    mesh.validate(path)?;
    Ok(mesh)
}

/// A list length or vertex index read as a number: `None` unless a non-negative integer.
fn as_index(v: f64) -> Option<usize> {
    (v >= 0.0 && v.fract() == 0.0 && v <= usize::MAX as f64).then_some(v as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `name` in a fresh folder of its own, removed when the returned guard drops.
    fn tmp(name: &str) -> (rodyn_testdata::TestDir, std::path::PathBuf) {
        let dir = rodyn_testdata::TestDir::new(&format!("ply-{name}"));
        let path = dir.join(name);
        (dir, path)
    }

    #[test]
    fn binary_round_trip() {
        let mesh = PlyMesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.5, -2.0]],
            normals: vec![[0.0, 0.0, 1.0]; 3],
            colors: vec![[255, 0, 7]; 3],
            faces: vec![[0, 1, 2]],
        };
        let (_dir_p, p) = tmp("m.ply");
        mesh.write(&p).unwrap();
        assert_eq!(PlyMesh::read(&p).unwrap(), mesh);
    }

    #[test]
    fn ascii_with_extra_properties_and_quads() {
        let text = "ply\nformat ascii 1.0\ncomment x\nelement vertex 4\nproperty double x\nproperty double y\n\
                    property double z\nproperty float confidence\nelement face 1\nproperty list uchar uint vertex_index\n\
                    end_header\n0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n4 0 1 2 3\n";
        let (_dir_p, p) = tmp("a.ply");
        std::fs::write(&p, text).unwrap();
        let m = PlyMesh::read(&p).unwrap();
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
        assert!(m.normals.is_empty() && m.colors.is_empty());
    }

    #[test]
    fn bad_files_are_named() {
        let (_dir_p, p) = tmp("bad.ply");
        std::fs::write(&p, "hello").unwrap();
        assert!(PlyMesh::read(&p).unwrap_err().to_string().contains("bad.ply"));
        let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
                    element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 1 1\n3 0 1 5\n";
        std::fs::write(&p, text).unwrap();
        let e = PlyMesh::read(&p).unwrap_err().to_string();
        assert!(e.contains("indexes past"), "{e}");
        let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0\n";
        std::fs::write(&p, text).unwrap();
        assert!(PlyMesh::read(&p).unwrap_err().to_string().contains("truncated"));
    }

    #[test]
    fn an_element_without_properties_and_a_huge_count_is_skipped_at_once() {
        // Seen while writing tests/fuzz_readers.rs (its random headers hung on it): this looped
        // 2^64 - 1 times.
        let (_dir_p, p) = tmp("huge.ply");
        let text = "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                    property float z\nelement extra 18446744073709551615\nend_header\n";
        std::fs::write(&p, [text.as_bytes(), &[0u8; 12]].concat()).unwrap();
        assert_eq!(PlyMesh::read(&p).unwrap().vertices, vec![[0.0; 3]]);
    }

    #[test]
    fn negative_and_fractional_face_indices_are_errors() {
        // Seen while writing tests/fuzz_readers.rs: `-1 as u32` saturated to 0, a silently wrong face.
        let (_dir_p, p) = tmp("neg.ply");
        for (face, what) in [("3 0 1 -1", "index -1"), ("3 0 1.5 2", "index 1.5"), ("-3 0 1 2", "length -3")] {
            let text = format!(
                "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                 element face 1\nproperty list int int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n{face}\n"
            );
            std::fs::write(&p, text).unwrap();
            let e = PlyMesh::read(&p).unwrap_err().to_string();
            assert!(e.contains("neg.ply") && e.contains(what), "{face}: {e}");
        }
    }
}
