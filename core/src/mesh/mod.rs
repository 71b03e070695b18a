//! Unstructured meshes from a mesher: nodes, first-order elements and the physical
//! groups that name their parts (Gmsh MSH 4.1, [`msh`]).
//!
//! A mesh is the discretisation of a user's part, beside the lattice: the FEM elements
//! come from its cells ([`crate::fem::unstructured`]), and sets and regions select its
//! nodes and cells by physical name. Coordinates are kept in three components, as the
//! file has them; a 2D mesh lies in the x–y plane.

pub mod msh;

use std::collections::BTreeMap;
use std::fmt;

/// The element types pdfem takes: first-order simplices and tensor-product cells, and
/// the points and lines that physical groups of lower dimension are made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ElementType {
    /// 1-node point (Gmsh type 15).
    Point,
    /// 2-node line (type 1).
    Line2,
    /// 3-node triangle (type 2).
    Tri3,
    /// 4-node quadrilateral (type 3).
    Quad4,
    /// 4-node tetrahedron (type 4).
    Tet4,
    /// 8-node hexahedron (type 5).
    Hex8,
}

impl ElementType {
    /// Its number of nodes.
    pub fn nodes(self) -> usize {
        match self {
            Self::Point => 1,
            Self::Line2 => 2,
            Self::Tri3 => 3,
            Self::Quad4 | Self::Tet4 => 4,
            Self::Hex8 => 8,
        }
    }

    /// Its dimension.
    pub fn dim(self) -> usize {
        match self {
            Self::Point => 0,
            Self::Line2 => 1,
            Self::Tri3 | Self::Quad4 => 2,
            Self::Tet4 | Self::Hex8 => 3,
        }
    }

    /// Its name in messages and in the summary.
    pub fn name(self) -> &'static str {
        match self {
            Self::Point => "point",
            Self::Line2 => "line",
            Self::Tri3 => "triangle",
            Self::Quad4 => "quadrilateral",
            Self::Tet4 => "tetrahedron",
            Self::Hex8 => "hexahedron",
        }
    }

    /// The VTK cell type (VTU output).
    pub fn vtk_type(self) -> u8 {
        match self {
            Self::Point => 1,
            Self::Line2 => 3,
            Self::Tri3 => 5,
            Self::Quad4 => 9,
            Self::Tet4 => 10,
            Self::Hex8 => 12,
        }
    }
}

/// A physical group: a name the mesher gave to a set of geometric entities.
#[derive(Clone, Debug, PartialEq)]
pub struct PhysicalGroup {
    /// Dimension of its entities (0 points … 3 volumes).
    pub dim: usize,
    /// Its tag in the file.
    pub tag: i32,
    /// Its name (empty when the file gave none).
    pub name: String,
}

/// A mesh as read: nodes in file order, elements grouped as the file has them.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    /// Node coordinates (m), three components.
    pub nodes: Vec<[f64; 3]>,
    /// The file's tag of each node.
    pub node_tags: Vec<u64>,
    /// Each element's type.
    pub kinds: Vec<ElementType>,
    /// The file's tag of each element.
    pub element_tags: Vec<u64>,
    /// Element `e`'s nodes are `connectivity[offsets[e]..offsets[e + 1]]` (node indices).
    pub offsets: Vec<usize>,
    /// Node indices of all elements, in the element's own (Gmsh) order.
    pub connectivity: Vec<u32>,
    /// Each element's geometric entity: (dimension, tag).
    pub entity: Vec<(u8, i32)>,
    /// The physical groups, by name.
    pub physical: Vec<PhysicalGroup>,
    /// Per geometric entity (dimension, tag): the physical tags it belongs to.
    pub entity_physicals: BTreeMap<(u8, i32), Vec<i32>>,
}

/// A mesh that cannot be used: where in the file, what is wrong and how to fix it.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshError {
    /// Where: the section and, in text files, the line (`$Elements, line 42`).
    pub place: String,
    /// What is wrong.
    pub problem: String,
    /// How to fix it.
    pub hint: String,
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.place, self.problem)?;
        if !self.hint.is_empty() {
            write!(f, "\n  hint: {}", self.hint)?;
        }
        Ok(())
    }
}

impl std::error::Error for MeshError {}

impl Mesh {
    /// Number of elements of every dimension.
    pub fn element_count(&self) -> usize {
        self.kinds.len()
    }

    /// Element `e`'s node indices.
    pub fn element(&self, e: usize) -> &[u32] {
        &self.connectivity[self.offsets[e]..self.offsets[e + 1]]
    }

    /// The highest dimension of its elements: the dimension of the body.
    pub fn dim(&self) -> usize {
        self.kinds.iter().map(|k| k.dim()).max().unwrap_or(0)
    }

    /// The elements of the body (those of [`Self::dim`]), in file order.
    pub fn cells(&self) -> Vec<usize> {
        let d = self.dim();
        (0..self.kinds.len())
            .filter(|&e| self.kinds[e].dim() == d)
            .collect()
    }

    /// The physical group called `name`, if any.
    pub fn group(&self, name: &str) -> Option<&PhysicalGroup> {
        self.physical.iter().find(|g| g.name == name)
    }

    /// The names of the physical groups, for messages.
    pub fn group_names(&self) -> Vec<String> {
        self.physical
            .iter()
            .map(|g| format!("\"{}\" ({}D)", g.name, g.dim))
            .collect()
    }

    /// Whether element `e` belongs to the physical group `g`.
    pub fn in_group(&self, e: usize, g: &PhysicalGroup) -> bool {
        let (dim, tag) = self.entity[e];
        dim as usize == g.dim
            && self
                .entity_physicals
                .get(&(dim, tag))
                .is_some_and(|p| p.contains(&g.tag))
    }

    /// The elements of the physical group `g`.
    pub fn group_elements(&self, g: &PhysicalGroup) -> Vec<usize> {
        (0..self.kinds.len())
            .filter(|&e| self.in_group(e, g))
            .collect()
    }

    /// The nodes of the physical group `g`'s elements, ascending.
    pub fn group_nodes(&self, g: &PhysicalGroup) -> Vec<usize> {
        let mut mark = vec![false; self.nodes.len()];
        for e in self.group_elements(g) {
            for &n in self.element(e) {
                mark[n as usize] = true;
            }
        }
        (0..mark.len()).filter(|&i| mark[i]).collect()
    }

    /// The element counts by type, for the summary: `[("triangle", 1479), …]`.
    pub fn counts_by_type(&self) -> Vec<(&'static str, usize)> {
        let mut out: Vec<(&'static str, usize)> = Vec::new();
        for k in &self.kinds {
            match out.iter_mut().find(|(n, _)| *n == k.name()) {
                Some(entry) => entry.1 += 1,
                None => out.push((k.name(), 1)),
            }
        }
        out
    }
}
