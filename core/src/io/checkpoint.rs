//! Checkpoints: the whole state of an explicit run in one binary file, written
//! atomically, so that `pdfem resume DIR` continues it to bitwise the same result.
//!
//! Layout (little-endian): the magic `PDFEMCK5`, the program version, a 64-bit hash of
//! the case ([`case_hash`]), then the sections in the order the run writes them (every vector is
//! its length followed by its items), and last the CRC-32 of everything before it. A
//! flipped bit anywhere is refused like a truncated file: a resumed run must be the
//! run that was interrupted, or nothing.

use std::ops::Range;

/// FNV-1a 64-bit hash of `bytes`: identifies the case a checkpoint belongs to.
pub fn hash(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The hash a checkpoint carries of its case: of the case's TOML as parsed and written
/// back, so that comments, blank lines and the layout of `DIR/case.toml` can change
/// without making the checkpoint another case's; a changed value (or a key's order)
/// still does. Text that does not parse (it cannot be resumed anyway) is hashed as is.
pub fn case_hash(text: &str) -> u64 {
    match text.parse::<toml::Table>() {
        Ok(t) => hash(toml::to_string(&t).unwrap_or_default().as_bytes()),
        Err(_) => hash(text.as_bytes()),
    }
}

/// The file's first bytes.
pub const MAGIC: &[u8; 8] = b"PDFEMCK5";

/// Appends values to a checkpoint; [`Encoder::finish`] seals it with its checksum.
#[derive(Default)]
pub struct Encoder {
    bytes: Vec<u8>,
}

impl Encoder {
    /// A new checkpoint with its header.
    pub fn new(case_hash: u64) -> Self {
        let mut e = Self::default();
        e.bytes.extend_from_slice(MAGIC);
        e.str(env!("CARGO_PKG_VERSION"));
        e.u64(case_hash);
        e
    }
    /// The finished file: the bytes so far and their CRC-32.
    pub fn finish(mut self) -> Vec<u8> {
        let crc = crc32fast::hash(&self.bytes);
        self.bytes.extend_from_slice(&crc.to_le_bytes());
        self.bytes
    }
    /// A u64.
    pub fn u64(&mut self, v: u64) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    /// An f64, bit for bit.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    /// A string.
    pub fn str(&mut self, s: &str) {
        self.u64(s.len() as u64);
        self.bytes.extend_from_slice(s.as_bytes());
    }
    /// A vector of f64.
    pub fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        for &x in v {
            self.f64(x);
        }
    }
    /// A vector of u64.
    pub fn u64s(&mut self, v: &[u64]) {
        self.u64(v.len() as u64);
        for &x in v {
            self.u64(x);
        }
    }
    /// A vector of bools.
    pub fn bools(&mut self, v: &[bool]) {
        self.u64(v.len() as u64);
        self.bytes.extend(v.iter().map(|&b| b as u8));
    }
}

/// Reads values back in the order they were written.
#[derive(Debug)]
pub struct Decoder<'a> {
    bytes: &'a [u8],
    at: usize,
}

/// Why a checkpoint cannot be used.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointError(pub String);

impl std::fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl<'a> Decoder<'a> {
    /// Checks the magic, the checksum, then the header against the program version and
    /// `case_hash`.
    pub fn open(bytes: &'a [u8], case_hash: u64) -> Result<Self, CheckpointError> {
        if bytes.len() >= 8 && bytes[..7] == MAGIC[..7] && bytes[..8] != MAGIC[..] {
            return Err(CheckpointError(
                "the checkpoint is in another format than this pdfem writes (an earlier build's): start the run again".into(),
            ));
        }
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(CheckpointError("not a pdfem checkpoint (bad magic)".into()));
        }
        let Some(body_len) = bytes.len().checked_sub(4).filter(|&n| n >= 8) else {
            return Err(CheckpointError("the checkpoint is truncated".into()));
        };
        let (body, tail) = bytes.split_at(body_len);
        let stored = u32::from_le_bytes(tail.try_into().expect("4 bytes"));
        let actual = crc32fast::hash(body);
        if stored != actual {
            return Err(CheckpointError(format!(
                "the checkpoint is damaged or truncated (CRC-32 {actual:08x}, recorded {stored:08x}): start the run again, or resume from a good copy"
            )));
        }
        let mut d = Self { bytes: body, at: 8 };
        let version = d.str()?;
        if version != env!("CARGO_PKG_VERSION") {
            return Err(CheckpointError(format!(
                "the checkpoint was written by pdfem {version}, this is {}: resume it with that version, or start the run again",
                env!("CARGO_PKG_VERSION")
            )));
        }
        let h = d.u64()?;
        if h != case_hash {
            return Err(CheckpointError(
                "the case file changed since the checkpoint was written (hash mismatch): restore it, or start the run again".into(),
            ));
        }
        Ok(d)
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CheckpointError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| CheckpointError("the checkpoint is truncated".into()))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    /// A u64.
    pub fn u64(&mut self) -> Result<u64, CheckpointError> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    /// An f64.
    pub fn f64(&mut self) -> Result<f64, CheckpointError> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn len(&mut self, item: usize) -> Result<usize, CheckpointError> {
        let n = self.u64()? as usize;
        if n.saturating_mul(item) > self.bytes.len() - self.at {
            return Err(CheckpointError("the checkpoint is truncated".into()));
        }
        Ok(n)
    }
    /// A string.
    pub fn str(&mut self) -> Result<String, CheckpointError> {
        let n = self.len(1)?;
        String::from_utf8(self.take(n)?.to_vec())
            .map_err(|_| CheckpointError("a checkpoint string is not UTF-8".into()))
    }
    /// A vector of f64.
    pub fn f64s(&mut self) -> Result<Vec<f64>, CheckpointError> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    /// A vector of f64 into `dst`, the part of an array it was written from; a vector
    /// of another length is refused with `differs` (what the mismatch means).
    pub fn f64s_into(&mut self, dst: &mut [f64], differs: &str) -> Result<(), CheckpointError> {
        fill(dst, self.f64s()?, differs)
    }
    /// [`Self::f64s_into`] for u64.
    pub fn u64s_into(&mut self, dst: &mut [u64], differs: &str) -> Result<(), CheckpointError> {
        fill(dst, self.u64s()?, differs)
    }
    /// A vector of u64.
    pub fn u64s(&mut self) -> Result<Vec<u64>, CheckpointError> {
        let n = self.len(8)?;
        (0..n).map(|_| self.u64()).collect()
    }
    /// A vector of bools.
    pub fn bools(&mut self) -> Result<Vec<bool>, CheckpointError> {
        let n = self.len(1)?;
        Ok(self.take(n)?.iter().map(|&b| b != 0).collect())
    }
}

/// What the per-slot fields of a checkpoint are read through: a [`Decoder`] over a
/// file in memory, or a [`PieceReader`] that streams a distributed checkpoint's piece
/// from disk.
pub trait FieldSource {
    /// An f64.
    fn f64(&mut self) -> Result<f64, CheckpointError>;
    /// A vector of f64 written from the slots `at` of an array, into the same slots of
    /// `dst` (the whole array) where they lie in `keep`: a rank that resumes keeps the
    /// slots its part holds and drops the rest. A vector of another length than `at`,
    /// or an `at` beyond `dst`, is refused with `differs`.
    fn f64s_kept(
        &mut self,
        dst: &mut [f64],
        at: &Range<usize>,
        keep: &[Range<usize>],
        differs: &str,
    ) -> Result<(), CheckpointError>;
    /// [`Self::f64s_kept`] for u64.
    fn u64s_kept(
        &mut self,
        dst: &mut [u64],
        at: &Range<usize>,
        keep: &[Range<usize>],
        differs: &str,
    ) -> Result<(), CheckpointError>;
}

impl FieldSource for Decoder<'_> {
    fn f64(&mut self) -> Result<f64, CheckpointError> {
        Decoder::f64(self)
    }
    fn f64s_kept(
        &mut self,
        dst: &mut [f64],
        at: &Range<usize>,
        keep: &[Range<usize>],
        differs: &str,
    ) -> Result<(), CheckpointError> {
        fill_kept(dst, self.f64s()?, at, keep, differs)
    }
    fn u64s_kept(
        &mut self,
        dst: &mut [u64],
        at: &Range<usize>,
        keep: &[Range<usize>],
        differs: &str,
    ) -> Result<(), CheckpointError> {
        fill_kept(dst, self.u64s()?, at, keep, differs)
    }
}

/// Reads a checkpoint file from disk in the order it was written, a value at a time
/// through a buffer, so that a piece of a distributed checkpoint is never held whole:
/// a resumed rank keeps the slots its part holds and its memory stays its part's. The
/// caller checks the file's length and CRC-32 first ([`crc_of_file`]): this reader
/// checks the magic, the program version and the case hash, and nothing else.
pub struct PieceReader {
    r: std::io::BufReader<std::fs::File>,
}

const TRUNCATED: &str = "the checkpoint is truncated";

impl PieceReader {
    /// Opens `path` and checks its header against the program version and `case_hash`.
    pub fn open(path: &std::path::Path, case_hash: u64) -> Result<Self, CheckpointError> {
        let f = std::fs::File::open(path)
            .map_err(|e| CheckpointError(format!("cannot read {}: {e}", path.display())))?;
        let mut p = Self {
            r: std::io::BufReader::with_capacity(1 << 20, f),
        };
        let mut magic = [0u8; 8];
        p.read(&mut magic)?;
        if &magic != MAGIC {
            return Err(CheckpointError("not a pdfem checkpoint (bad magic)".into()));
        }
        let n = p.u64()? as usize;
        let mut version = vec![0u8; n.min(256)];
        p.read(&mut version)?;
        if n > 256 || version != env!("CARGO_PKG_VERSION").as_bytes() {
            return Err(CheckpointError(format!(
                "the checkpoint piece {} was written by another pdfem version",
                path.display()
            )));
        }
        if p.u64()? != case_hash {
            return Err(CheckpointError(
                "the case file changed since the checkpoint was written (hash mismatch): restore it, or start the run again".into(),
            ));
        }
        Ok(p)
    }
    fn read(&mut self, buf: &mut [u8]) -> Result<(), CheckpointError> {
        use std::io::Read;
        self.r
            .read_exact(buf)
            .map_err(|_| CheckpointError(TRUNCATED.into()))
    }
    /// A u64.
    pub fn u64(&mut self) -> Result<u64, CheckpointError> {
        let mut b = [0u8; 8];
        self.read(&mut b)?;
        Ok(u64::from_le_bytes(b))
    }
    /// A vector's items, written from the slots `at`, each into `put(slot, bits)`
    /// where the slot lies in `keep`.
    fn kept(
        &mut self,
        at: &Range<usize>,
        keep: &[Range<usize>],
        len: usize,
        differs: &str,
        mut put: impl FnMut(usize, u64),
    ) -> Result<(), CheckpointError> {
        let n = self.u64()? as usize;
        if n != at.len() || at.end > len {
            return Err(CheckpointError(differs.into()));
        }
        // `keep` ascends: walk it beside the values.
        let mut k = keep.partition_point(|r| r.end <= at.start);
        for i in at.clone() {
            let v = self.u64()?;
            while k < keep.len() && keep[k].end <= i {
                k += 1;
            }
            if k < keep.len() && keep[k].contains(&i) {
                put(i, v);
            }
        }
        Ok(())
    }
}

impl FieldSource for PieceReader {
    fn f64(&mut self) -> Result<f64, CheckpointError> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn f64s_kept(
        &mut self,
        dst: &mut [f64],
        at: &Range<usize>,
        keep: &[Range<usize>],
        differs: &str,
    ) -> Result<(), CheckpointError> {
        let len = dst.len();
        self.kept(at, keep, len, differs, |i, v| dst[i] = f64::from_bits(v))
    }
    fn u64s_kept(
        &mut self,
        dst: &mut [u64],
        at: &Range<usize>,
        keep: &[Range<usize>],
        differs: &str,
    ) -> Result<(), CheckpointError> {
        let len = dst.len();
        self.kept(at, keep, len, differs, |i, v| dst[i] = v)
    }
}

/// The length (bytes) and CRC-32 of the file at `path`, read through a buffer.
pub fn crc_of_file(path: &std::path::Path) -> std::io::Result<(u64, u32)> {
    use std::io::Read;
    if !std::fs::metadata(path)?.is_file() {
        // A device (a piece replaced by a link to /dev/zero) never ends.
        return Err(std::io::Error::other("not a regular file"));
    }
    let mut f = std::fs::File::open(path)?;
    let mut h = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut len = 0u64;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
        len += n as u64;
    }
    Ok((len, h.finalize()))
}

/// `got`, written from the slots `at`, into those of them in `keep` of `dst`.
fn fill_kept<T: Copy>(
    dst: &mut [T],
    got: Vec<T>,
    at: &Range<usize>,
    keep: &[Range<usize>],
    differs: &str,
) -> Result<(), CheckpointError> {
    if got.len() != at.len() || at.end > dst.len() {
        return Err(CheckpointError(differs.into()));
    }
    for k in keep {
        let (lo, hi) = (at.start.max(k.start), at.end.min(k.end));
        if lo < hi {
            dst[lo..hi].copy_from_slice(&got[lo - at.start..hi - at.start]);
        }
    }
    Ok(())
}

/// `got` into `dst`, refused with `differs` where the lengths differ.
fn fill<T: Copy>(dst: &mut [T], got: Vec<T>, differs: &str) -> Result<(), CheckpointError> {
    if got.len() != dst.len() {
        return Err(CheckpointError(differs.into()));
    }
    dst.copy_from_slice(&got);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let mut e = Encoder::new(42);
        e.f64(-0.0);
        e.f64s(&[1.5, f64::NAN]);
        e.u64s(&[7]);
        e.bools(&[true, false]);
        let bytes = e.finish();
        let mut d = Decoder::open(&bytes, 42).unwrap();
        assert_eq!(d.f64().unwrap().to_bits(), (-0.0f64).to_bits());
        let v = d.f64s().unwrap();
        assert!(v[0] == 1.5 && v[1].is_nan());
        assert_eq!(d.u64s().unwrap(), vec![7]);
        assert_eq!(d.bools().unwrap(), vec![true, false]);
        assert!(Decoder::open(&bytes, 43)
            .unwrap_err()
            .0
            .contains("case file changed"));
        assert!(Decoder::open(&bytes[..5], 42).is_err());
        // Every cut and every single flipped bit is refused.
        for cut in 0..bytes.len() {
            assert!(Decoder::open(&bytes[..cut], 42).is_err(), "cut at {cut}");
        }
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            assert!(Decoder::open(&b, 42).is_err(), "bit {bit}");
        }
    }
}
