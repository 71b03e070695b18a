//! A reader of Gmsh's MSH 4.1 format, text and binary: the sections a mesh needs
//! (`$MeshFormat`, `$PhysicalNames`, `$Entities`, `$Nodes`, `$Elements`); any other
//! section is skipped to its `$End…` line.
//!
//! Why our own: the one Rust reader (`mshio`) drops physical names, which are how a
//! case names its sets and regions, and is no longer maintained. The format is small
//! and documented (gmsh.info/doc/texinfo, "MSH file format"); every count read is
//! checked against what is left of the file before anything is allocated, so a
//! truncated or corrupted file is an error that names the section and line (text) or
//! byte (binary), never a panic or an allocation the size of a garbage number.

use super::{ElementType, Mesh, MeshError, PhysicalGroup};
use std::collections::HashMap;
use std::path::Path;

/// Reads the mesh file at `path`.
pub fn read_file(path: &Path) -> Result<Mesh, MeshError> {
    // A FIFO or a device would be read until it ends, which may be never.
    if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
        return Err(MeshError {
            place: path.display().to_string(),
            problem: "is not a regular file".into(),
            hint: "give the path of a .msh file".into(),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| MeshError {
        place: path.display().to_string(),
        problem: format!("cannot read the mesh file: {e}"),
        hint: "check the path (relative to the case file) and the file's permissions".into(),
    })?;
    parse(&bytes)
}

/// Reads a mesh from the bytes of an MSH 4.1 file.
pub fn parse(bytes: &[u8]) -> Result<Mesh, MeshError> {
    let mut c = Cursor {
        bytes,
        pos: 0,
        line: 1,
        binary: false,
        section: String::new(),
    };
    let mut mesh = Mesh::default();
    let mut seen_format = false;
    let mut node_index: HashMap<u64, u32> = HashMap::new();
    let mut have_nodes = false;
    let mut have_elements = false;
    while let Some(header) = c.header()? {
        if !seen_format && header != "$MeshFormat" {
            return Err(c.error(
                "the file does not start with $MeshFormat: it is not a Gmsh MSH file",
                HINT_FILE,
            ));
        }
        let name = header
            .strip_prefix('$')
            .ok_or_else(|| {
                c.error(
                    format!(
                        "expected a section header such as $Nodes, found \"{}\"",
                        clip(&header)
                    ),
                    HINT_FILE,
                )
            })?
            .to_string();
        c.section = name.clone();
        match name.as_str() {
            "MeshFormat" => {
                mesh_format(&mut c)?;
                seen_format = true;
            }
            "PhysicalNames" => physical_names(&mut c, &mut mesh)?,
            "Entities" => entities(&mut c, &mut mesh)?,
            "Nodes" => {
                nodes(&mut c, &mut mesh, &mut node_index)?;
                have_nodes = true;
            }
            "Elements" => {
                if !have_nodes {
                    return Err(c.error("$Elements comes before $Nodes", HINT_FILE));
                }
                elements(&mut c, &mut mesh, &node_index)?;
                have_elements = true;
            }
            _ => {
                c.skip_section(&name)?;
                continue;
            }
        }
        c.end(&name)?;
    }
    if !seen_format {
        return Err(MeshError {
            place: "start of file".into(),
            problem: "the file is empty or not a Gmsh MSH file (no $MeshFormat)".into(),
            hint: HINT_FILE.into(),
        });
    }
    if !have_nodes || !have_elements {
        return Err(MeshError {
            place: "end of file".into(),
            problem: format!(
                "the file has no {} section",
                if have_nodes { "$Elements" } else { "$Nodes" }
            ),
            hint: "the file is truncated, or was saved without a mesh: mesh it (gmsh -2 or -3) and save again".into(),
        });
    }
    if mesh.cells().is_empty() {
        return Err(MeshError {
            place: "$Elements".into(),
            problem: "the mesh has no triangles, quadrilaterals, tetrahedra or hexahedra".into(),
            hint: "mesh the surfaces (gmsh -2) or volumes (gmsh -3); with physical groups defined, Gmsh saves only their elements, so give the body a Physical Surface or Physical Volume".into(),
        });
    }
    Ok(mesh)
}

const HINT_FILE: &str =
    "write the mesh with Gmsh as MSH 4.1 (gmsh -format msh41, or Mesh.MshFileVersion = 4.1)";

fn clip(s: &str) -> String {
    s.chars().take(40).collect()
}

/// A position in the file: lines count in text sections, bytes in binary ones.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
    binary: bool,
    section: String,
}

impl Cursor<'_> {
    fn error(&self, problem: impl Into<String>, hint: &str) -> MeshError {
        let section = if self.section.is_empty() {
            "file".to_string()
        } else {
            format!("${}", self.section)
        };
        let place =
            if self.binary && !["MeshFormat", "PhysicalNames"].contains(&self.section.as_str()) {
                format!("{section}, byte {}", self.pos)
            } else {
                format!("{section}, line {}", self.line)
            };
        MeshError {
            place,
            problem: problem.into(),
            hint: hint.into(),
        }
    }

    fn truncated(&self) -> MeshError {
        self.error(
            "the file ends in the middle of this section",
            "the file is truncated: save the mesh again",
        )
    }

    fn left(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn skip_blank(&mut self) {
        while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
            if self.bytes[self.pos] == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
    }

    /// The next text line (without its line end), or None at the end of the file.
    fn text_line(&mut self) -> Option<String> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let rest = &self.bytes[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        let line = String::from_utf8_lossy(&rest[..end])
            .trim_end_matches('\r')
            .to_string();
        self.pos += (end + 1).min(rest.len());
        self.line += 1;
        Some(line)
    }

    /// The next section header, skipping blank lines; None at the end of the file.
    fn header(&mut self) -> Result<Option<String>, MeshError> {
        self.skip_blank();
        Ok(self.text_line().map(|l| l.trim().to_string()))
    }

    /// Expects `$End<name>` next.
    fn end(&mut self, name: &str) -> Result<(), MeshError> {
        self.skip_blank();
        let want = format!("$End{name}");
        match self.text_line() {
            Some(l) if l.trim() == want => Ok(()),
            Some(l) => Err(self.error(
                format!("expected {want}, found \"{}\": the section holds more or fewer entries than its header says", clip(l.trim())),
                "the file is damaged: save the mesh again with Gmsh",
            )),
            None => Err(self.truncated()),
        }
    }

    fn skip_section(&mut self, name: &str) -> Result<(), MeshError> {
        let want = format!("$End{name}");
        let rest = &self.bytes[self.pos..];
        match rest.windows(want.len()).position(|w| w == want.as_bytes()) {
            Some(at) => {
                self.line += rest[..at].iter().filter(|&&b| b == b'\n').count();
                self.pos += at;
                self.text_line();
                Ok(())
            }
            None => Err(self.error(
                format!("no {want}"),
                "the file is truncated: save the mesh again",
            )),
        }
    }

    /// The next whitespace-separated token of a text section.
    fn token(&mut self) -> Result<&str, MeshError> {
        self.skip_blank();
        let start = self.pos;
        while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if start == self.pos {
            return Err(self.truncated());
        }
        std::str::from_utf8(&self.bytes[start..self.pos])
            .map_err(|_| self.error("a number holds bytes that are not text", HINT_FILE))
    }

    fn raw<const N: usize>(&mut self) -> Result<[u8; N], MeshError> {
        if self.left() < N {
            return Err(self.truncated());
        }
        let mut b = [0u8; N];
        b.copy_from_slice(&self.bytes[self.pos..self.pos + N]);
        self.pos += N;
        Ok(b)
    }

    fn parse_token<T: std::str::FromStr>(&mut self, what: &str) -> Result<T, MeshError> {
        let t = self.token()?.to_string();
        t.parse().map_err(|_| {
            self.error(
                format!("expected {what}, found \"{}\"", clip(&t)),
                "the file is damaged or not MSH 4.1: save the mesh again with Gmsh",
            )
        })
    }

    /// A size_t (binary) or a non-negative integer (text).
    fn size(&mut self) -> Result<u64, MeshError> {
        if self.binary {
            Ok(u64::from_le_bytes(self.raw::<8>()?))
        } else {
            self.parse_token("a count")
        }
    }

    /// An int (binary) or an integer (text).
    fn int(&mut self) -> Result<i32, MeshError> {
        if self.binary {
            Ok(i32::from_le_bytes(self.raw::<4>()?))
        } else {
            self.parse_token("an integer")
        }
    }

    fn real(&mut self) -> Result<f64, MeshError> {
        let v = if self.binary {
            f64::from_le_bytes(self.raw::<8>()?)
        } else {
            self.parse_token("a number")?
        };
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.error(
                "a coordinate is not a finite number",
                "the file is damaged: save the mesh again",
            ))
        }
    }

    /// A count of entries each at least `min_bytes` long: checked against what is left
    /// of the file, so that a damaged count cannot ask for terabytes.
    fn count(&mut self, what: &str, min_bytes: usize) -> Result<usize, MeshError> {
        let n = self.size()?;
        let room = self.left() / min_bytes.max(1);
        if n > room as u64 {
            return Err(self.error(
                format!("the header announces {n} {what}, more than the rest of the file can hold"),
                "the file is truncated or damaged: save the mesh again",
            ));
        }
        Ok(n as usize)
    }
}

fn mesh_format(c: &mut Cursor) -> Result<(), MeshError> {
    let line = c.text_line().ok_or_else(|| c.truncated())?;
    let f: Vec<&str> = line.split_whitespace().collect();
    if f.len() != 3 {
        return Err(c.error(
            format!(
                "expected \"version file-type data-size\", found \"{}\"",
                clip(&line)
            ),
            HINT_FILE,
        ));
    }
    if f[0] != "4.1" {
        return Err(c.error(
            format!("MSH version {} is not read; pdfem reads MSH 4.1", f[0]),
            "save the mesh as MSH 4.1: gmsh -format msh41, or Mesh.MshFileVersion = 4.1 in the .geo file",
        ));
    }
    if f[2] != "8" {
        return Err(c.error(
            format!(
                "data size {} (the writer's size_t) is not read; pdfem reads 8",
                f[2]
            ),
            "save the mesh with a 64-bit Gmsh",
        ));
    }
    match f[1] {
        "0" => {}
        "1" => {
            c.binary = true;
            let one = i32::from_le_bytes(c.raw::<4>()?);
            if one != 1 {
                return Err(c.error(
                    "the binary file is big-endian (or damaged): pdfem reads little-endian files",
                    "save the mesh as text (Mesh.Binary = 0) or on a little-endian machine",
                ));
            }
        }
        other => {
            return Err(c.error(
                format!("file type {other} is neither 0 (text) nor 1 (binary)"),
                HINT_FILE,
            ))
        }
    }
    Ok(())
}

/// `$PhysicalNames`: text even in binary files.
fn physical_names(c: &mut Cursor, mesh: &mut Mesh) -> Result<(), MeshError> {
    let was = c.binary;
    c.binary = false;
    let n = c.count("physical names", 6)?;
    for _ in 0..n {
        let dim: i32 = c.parse_token("a dimension")?;
        let tag: i32 = c.parse_token("a physical tag")?;
        c.skip_blank();
        let line = c.text_line().ok_or_else(|| c.truncated())?;
        c.line -= 1;
        let name = line.trim();
        let name = name
            .strip_prefix('"')
            .and_then(|s| s.strip_suffix('"'))
            .ok_or_else(|| {
                c.error(
                    format!(
                        "a physical name must be in double quotes, found {}",
                        clip(name)
                    ),
                    HINT_FILE,
                )
            })?;
        c.line += 1;
        if !(0..=3).contains(&dim) {
            return Err(c.error(
                format!("physical group \"{name}\" has dimension {dim}"),
                HINT_FILE,
            ));
        }
        mesh.physical.push(PhysicalGroup {
            dim: dim as usize,
            tag,
            name: name.to_string(),
        });
    }
    c.binary = was;
    Ok(())
}

fn entities(c: &mut Cursor, mesh: &mut Mesh) -> Result<(), MeshError> {
    let counts: Vec<usize> = (0..4)
        .map(|_| c.count("entities", 8))
        .collect::<Result<_, _>>()?;
    for (dim, &n) in counts.iter().enumerate() {
        for _ in 0..n {
            let tag = c.int()?;
            let coords = if dim == 0 { 3 } else { 6 };
            for _ in 0..coords {
                c.real()?;
            }
            let np = c.count("physical tags", 1)?;
            let tags: Vec<i32> = (0..np).map(|_| c.int()).collect::<Result<_, _>>()?;
            if dim > 0 {
                let nb = c.count("bounding entities", 1)?;
                for _ in 0..nb {
                    c.int()?;
                }
            }
            if !tags.is_empty() {
                mesh.entity_physicals.insert((dim as u8, tag), tags);
            }
        }
    }
    Ok(())
}

fn nodes(c: &mut Cursor, mesh: &mut Mesh, index: &mut HashMap<u64, u32>) -> Result<(), MeshError> {
    let blocks = c.count("node blocks", 4)?;
    let total = c.count("nodes", 4)?;
    c.size()?;
    c.size()?;
    mesh.nodes.reserve(total);
    mesh.node_tags.reserve(total);
    for _ in 0..blocks {
        let dim = c.int()?;
        c.int()?;
        let parametric = c.int()?;
        let n = c.count("nodes in a block", 8)?;
        if !(0..=3).contains(&dim) || !(0..=1).contains(&parametric) {
            return Err(c.error(
                format!("a node block of dimension {dim}, parametric {parametric}"),
                HINT_FILE,
            ));
        }
        let first = mesh.node_tags.len();
        for _ in 0..n {
            let tag = c.size()?;
            if index.insert(tag, mesh.node_tags.len() as u32).is_some() {
                return Err(c.error(
                    format!("node {tag} is listed twice"),
                    "the file is damaged: save the mesh again",
                ));
            }
            mesh.node_tags.push(tag);
        }
        let params = if parametric == 1 { dim as usize } else { 0 };
        for _ in first..mesh.node_tags.len() {
            let p = [c.real()?, c.real()?, c.real()?];
            for _ in 0..params {
                c.real()?;
            }
            mesh.nodes.push(p);
        }
    }
    if mesh.nodes.len() != total {
        return Err(c.error(
            format!(
                "the header announces {total} nodes, the blocks hold {}",
                mesh.nodes.len()
            ),
            "the file is damaged: save the mesh again",
        ));
    }
    Ok(())
}

/// The type numbers of Gmsh's element types that pdfem does not take, with what to do.
fn unsupported(code: i32) -> (String, &'static str) {
    let name = match code {
        6 => "6-node prism",
        7 => "5-node pyramid",
        8 => "3-node second-order line",
        9 => "6-node second-order triangle",
        10 => "9-node second-order quadrilateral",
        11 => "10-node second-order tetrahedron",
        12 => "27-node second-order hexahedron",
        13 => "18-node second-order prism",
        14 => "14-node second-order pyramid",
        16 => "8-node second-order quadrilateral",
        17 => "20-node second-order hexahedron",
        18 => "15-node second-order prism",
        19 => "13-node second-order pyramid",
        _ => "higher-order or special element",
    };
    let hint = match code {
        6 | 7 => "mesh volumes with tetrahedra only, or with hexahedra only (transfinite, recombined): pdfem takes 4-node tetrahedra and 8-node hexahedra",
        _ => "pdfem takes first-order elements: remesh with Mesh.ElementOrder = 1 (Gmsh's default; gmsh -order 1)",
    };
    (format!("element type {code} ({name})"), hint)
}

fn elements(c: &mut Cursor, mesh: &mut Mesh, index: &HashMap<u64, u32>) -> Result<(), MeshError> {
    let blocks = c.count("element blocks", 4)?;
    let total = c.count("elements", 4)?;
    c.size()?;
    c.size()?;
    mesh.kinds.reserve(total);
    mesh.offsets.reserve(total + 1);
    if mesh.offsets.is_empty() {
        mesh.offsets.push(0);
    }
    for _ in 0..blocks {
        let dim = c.int()?;
        let tag = c.int()?;
        let code = c.int()?;
        let n = c.count("elements in a block", 8)?;
        let kind = match code {
            15 => ElementType::Point,
            1 => ElementType::Line2,
            2 => ElementType::Tri3,
            3 => ElementType::Quad4,
            4 => ElementType::Tet4,
            5 => ElementType::Hex8,
            _ => {
                let (what, hint) = unsupported(code);
                return Err(c.error(format!("{what} is not supported"), hint));
            }
        };
        if dim as usize != kind.dim() {
            return Err(c.error(
                format!(
                    "a block of {}s on an entity of dimension {dim}",
                    kind.name()
                ),
                "the file is damaged: save the mesh again",
            ));
        }
        for _ in 0..n {
            let element_tag = c.size()?;
            for _ in 0..kind.nodes() {
                let t = c.size()?;
                let &i = index.get(&t).ok_or_else(|| {
                    c.error(
                        format!("an element names node {t}, which $Nodes does not list"),
                        "the file is damaged: save the mesh again",
                    )
                })?;
                mesh.connectivity.push(i);
            }
            mesh.kinds.push(kind);
            mesh.element_tags.push(element_tag);
            mesh.offsets.push(mesh.connectivity.len());
            mesh.entity.push((dim as u8, tag));
        }
    }
    if mesh.kinds.len() != total {
        return Err(c.error(
            format!(
                "the header announces {total} elements, the blocks hold {}",
                mesh.kinds.len()
            ),
            "the file is damaged: save the mesh again",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$PhysicalNames\n2\n1 7 \"edge\"\n2 8 \"body\"\n$EndPhysicalNames\n$Entities\n0 1 1 0\n3 0 0 0 1 0 0 1 7 0\n5 0 0 0 1 1 0 1 8 0\n$EndEntities\n$Nodes\n2 3 1 30\n1 3 0 2\n10\n20\n0 0 0\n1 0 0\n2 5 0 1\n30\n0 1 0\n$EndNodes\n$Comments\nanything $Nodes\n$EndComments\n$Elements\n2 2 1 2\n1 3 1 1\n1 10 20\n2 5 2 1\n2 10 20 30\n$EndElements\n";

    #[test]
    fn small_text_file_with_groups_and_sparse_tags() {
        let m = parse(SMALL.as_bytes()).unwrap();
        assert_eq!(
            m.nodes,
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        );
        assert_eq!(m.kinds, vec![ElementType::Line2, ElementType::Tri3]);
        assert_eq!(m.element(1), &[0, 1, 2]);
        assert_eq!(m.dim(), 2);
        let edge = m.group("edge").unwrap();
        assert_eq!(m.group_nodes(edge), vec![0, 1]);
        assert_eq!(m.group_elements(m.group("body").unwrap()), vec![1]);
    }

    #[test]
    fn damaged_files_name_the_section_and_line() {
        let cases: [(&str, &str, &str); 5] = [
            ("4.1 0 8", "2.2 0 8", "version 2.2"),
            (
                "2 5 2 1\n2 10 20 30",
                "2 5 9 1\n2 10 20 30",
                "element type 9",
            ),
            ("2 10 20 30", "2 10 20 99", "node 99"),
            (
                "0 1 0\n$EndNodes",
                "0 1 0\n0 0 0\n$EndNodes",
                "expected $EndNodes",
            ),
            ("$EndElements\n", "", "truncated"),
        ];
        for (from, to, want) in cases {
            let text = SMALL.replacen(from, to, 1);
            let e = parse(text.as_bytes()).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(want), "{msg}");
            assert!(msg.contains("line") || msg.contains("file"), "{msg}");
        }
        let cut = &SMALL.as_bytes()[..SMALL.find("$Elements").unwrap() + 30];
        let e = parse(cut).unwrap_err();
        assert!(e.to_string().contains("$Elements"), "{e}");
        assert!(parse(b"").is_err());
        assert!(parse(b"hello\n")
            .unwrap_err()
            .to_string()
            .contains("not a Gmsh"));
        let huge = SMALL.replacen("2 3 1 30", "2 99999999999 1 30", 1);
        assert!(parse(huge.as_bytes())
            .unwrap_err()
            .to_string()
            .contains("more than the rest"));
    }

    #[test]
    fn every_prefix_of_a_file_is_an_error_or_a_mesh_never_a_panic() {
        for cut in 0..SMALL.len() {
            let _ = parse(&SMALL.as_bytes()[..cut]);
        }
    }
}
