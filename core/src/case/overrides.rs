//! `--set key.path=value`: change any key of a case without copying the file.

use super::{CaseError, CaseSpec};

/// Applies `key.path=value` overrides to the case text and re-reads it. A value is read
/// as TOML (`3`, `2.5e-3`, `"constant"`, `[0, 1]`, `true`), or as a string if it is not
/// valid TOML. Array entries are addressed by index: `crack.0.b=[0.1, 0.2]`.
pub fn apply_overrides(text: &str, file: &str, sets: &[String]) -> Result<CaseSpec, CaseError> {
    apply_overrides_text(text, file, sets).map(|(c, _)| c)
}

/// [`apply_overrides`], also returning the merged case text (what a checkpoint
/// records, so that `pdfem resume` runs exactly the same case).
pub fn apply_overrides_text(
    text: &str,
    file: &str,
    sets: &[String],
) -> Result<(CaseSpec, String), CaseError> {
    let mut root: toml::Value =
        toml::from_str(text).map_err(|e| located(file, "", e.message().to_string(), ""))?;
    for s in sets {
        let (path, raw) = s.split_once('=').ok_or_else(|| {
            located(
                file,
                s,
                "an override needs the form key.path=value".into(),
                "e.g. --set lattice.spacing=0.002",
            )
        })?;
        set_value(&mut root, path, override_value(raw), file)?;
    }
    merge(&root, file)
}

/// The value of `--set key=RAW`: RAW read as TOML, or as a string if it is not TOML.
pub fn override_value(raw: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()))
}

/// Sets the key at `path` (`solver.safety`, `crack.0.b`) in a parsed case, creating
/// tables on the way; list entries must exist. `file` names the case in errors.
pub fn set_value(
    root: &mut toml::Value,
    path: &str,
    value: toml::Value,
    file: &str,
) -> Result<(), CaseError> {
    let mut cur = root;
    let parts: Vec<&str> = path.split('.').collect();
    for (n, part) in parts.iter().enumerate() {
        let last = n + 1 == parts.len();
        cur = match cur {
            toml::Value::Table(t) => {
                if last {
                    t.insert(part.to_string(), value);
                    return Ok(());
                }
                t.entry(part.to_string())
                    .or_insert_with(|| toml::Value::Table(Default::default()))
            }
            toml::Value::Array(a) => {
                let idx: usize = part.parse().map_err(|_| {
                    located(
                        file,
                        path,
                        format!("`{part}` is not an index into a list"),
                        "use a number: crack.0.a=[0, 0]",
                    )
                })?;
                let len = a.len();
                let slot = a.get_mut(idx).ok_or_else(|| {
                    located(
                        file,
                        path,
                        format!("index {idx} is past the end of a list of {len}"),
                        "",
                    )
                })?;
                if last {
                    *slot = value;
                    return Ok(());
                }
                slot
            }
            _ => {
                return Err(located(
                    file,
                    path,
                    format!("`{part}` is inside a value that is not a table"),
                    "",
                ))
            }
        };
    }
    Ok(())
}

/// The case that a modified tree describes, and its text.
pub fn merge(root: &toml::Value, file: &str) -> Result<(CaseSpec, String), CaseError> {
    let merged = toml::to_string(root).map_err(|e| located(file, "", e.to_string(), ""))?;
    let mut case = CaseSpec::from_toml(&merged, file).map_err(|mut e| {
        e.position = None;
        e.message = format!("{} (after overrides)", e.message);
        e
    })?;
    case.description = case.description.trim().to_string();
    Ok((case, merged))
}

fn located(file: &str, key: &str, message: String, hint: &str) -> CaseError {
    CaseError {
        file: file.to_string(),
        position: None,
        key: key.to_string(),
        message,
        hint: hint.to_string(),
    }
}
