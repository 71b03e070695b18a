//! Files a run writes: CSV tables, snapshots, pictures, checkpoints (the JSON summary
//! is `simulation::summary`). Every file is written atomically (temporary file, fsync,
//! rename), so a kill at any moment leaves the last complete version readable.

pub mod checkpoint;
pub mod pictures;
pub mod vtu;

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Reads a file that must be a regular one, and no larger than the memory this machine
/// has free: a FIFO or a device (a checkpoint replaced by a link to /dev/zero) would be
/// read until memory runs out, and so would a file larger than it.
pub fn read_regular(path: &Path) -> std::io::Result<Vec<u8>> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::other("not a regular file"));
    }
    if let Some(free) = crate::memory::available_memory() {
        if meta.len() as f64 > free {
            return Err(std::io::Error::other(format!(
                "{} bytes, more than the {:.0} MiB of memory free: not a checkpoint this machine can read",
                meta.len(),
                free / 1048576.0
            )));
        }
    }
    std::fs::read(path)
}

/// [`write_atomic`] of what `fill` writes, through a buffer: a large table (a
/// `final.csv` of millions of nodes) is never held whole in memory.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp"));
    let written = (|| {
        let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
        fill(&mut f)?;
        let f = f.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    // A full disk fails in write_all or sync_all: leave no half-written temporary.
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Columns that count things (steps, iterations, bonds): written as integers.
pub const INTEGER_COLUMNS: &[&str] = &[
    "step",
    "iteration",
    "broken_bonds",
    "adr_iterations",
    "solves",
];

/// The unit of a history column, read off its name's suffix (`time_s`: `"s"`,
/// `top_fy_N`: `"N"`): `"count"` for the integer columns, `"1"` for a dimensionless one.
pub fn column_unit(name: &str) -> &'static str {
    if INTEGER_COLUMNS.contains(&name) {
        return "count";
    }
    match name.rsplit_once('_').map(|(_, u)| u) {
        Some("s") => "s",
        Some("J") => "J",
        Some("N") => "N",
        Some("m") => "m",
        Some("Pa") => "Pa",
        _ => "1",
    }
}

/// A table of numbers with named columns (units in the names), written as CSV.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    /// Column names, e.g. `time_s`.
    pub columns: Vec<String>,
    /// Rows, each as long as `columns`.
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// An empty table with these columns.
    pub fn new(columns: Vec<String>) -> Self {
        Self {
            columns,
            rows: Vec::new(),
        }
    }

    /// CSV text: a header line, then one line per row, counts ([`INTEGER_COLUMNS`]) as
    /// integers, other numbers in shortest round-trip form.
    pub fn to_csv(&self) -> String {
        let mut s = self.columns.join(",");
        s.push('\n');
        let integer: Vec<bool> = self
            .columns
            .iter()
            .map(|c| INTEGER_COLUMNS.contains(&c.as_str()))
            .collect();
        for r in &self.rows {
            let line: Vec<String> = r
                .iter()
                .zip(&integer)
                .map(|(v, &int)| {
                    if int && v.fract() == 0.0 && v.abs() < 9e15 {
                        format!("{}", *v as i64)
                    } else {
                        format!("{v:e}")
                    }
                })
                .collect();
            s.push_str(&line.join(","));
            s.push('\n');
        }
        s
    }

    /// The values of a column, if it exists.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let k = self.columns.iter().position(|c| c == name)?;
        Some(self.rows.iter().map(|r| r[k]).collect())
    }
}
