//! A minimal JSON value and writer for `summary.json` (no dependency needed for it).

use std::fmt::Write;

/// A JSON value.
#[derive(Clone, Debug, PartialEq)]
pub enum Json {
    /// null
    Null,
    /// true / false
    Bool(bool),
    /// A number (non-finite numbers are written as null).
    Num(f64),
    /// A string.
    Str(String),
    /// A list.
    Arr(Vec<Json>),
    /// An object, keys in insertion order.
    Obj(Vec<(String, Json)>),
}

impl Json {
    /// An empty object.
    pub fn obj() -> Self {
        Json::Obj(Vec::new())
    }

    /// Sets `key` (replacing it if present) and returns self, for chaining.
    pub fn with(mut self, key: &str, v: impl Into<Json>) -> Self {
        self.set(key, v);
        self
    }

    /// Sets `key` in an object.
    pub fn set(&mut self, key: &str, v: impl Into<Json>) {
        if let Json::Obj(m) = self {
            let v = v.into();
            if let Some(e) = m.iter_mut().find(|(k, _)| k == key) {
                e.1 = v;
            } else {
                m.push((key.to_string(), v));
            }
        }
    }

    /// The value of `key` in an object.
    pub fn get(&self, key: &str) -> Option<&Json> {
        match self {
            Json::Obj(m) => m.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    /// Pretty JSON text.
    pub fn to_string_pretty(&self) -> String {
        let mut s = String::new();
        self.write(&mut s, 0);
        s.push('\n');
        s
    }

    fn write(&self, s: &mut String, ind: usize) {
        match self {
            Json::Null => s.push_str("null"),
            Json::Bool(b) => s.push_str(if *b { "true" } else { "false" }),
            Json::Num(x) => {
                if x.is_finite() {
                    if x.fract() == 0.0 && x.abs() < 1e15 {
                        let _ = write!(s, "{}", *x as i64);
                    } else {
                        // Debug is Rust's shortest round-trip form, exponent only when needed.
                        let _ = write!(s, "{x:?}");
                    }
                } else {
                    s.push_str("null")
                }
            }
            Json::Str(t) => {
                s.push('"');
                for c in t.chars() {
                    match c {
                        '"' => s.push_str("\\\""),
                        '\\' => s.push_str("\\\\"),
                        '\n' => s.push_str("\\n"),
                        c if (c as u32) < 0x20 => {
                            let _ = write!(s, "\\u{:04x}", c as u32);
                        }
                        c => s.push(c),
                    }
                }
                s.push('"');
            }
            Json::Arr(v) => {
                s.push('[');
                for (n, x) in v.iter().enumerate() {
                    if n > 0 {
                        s.push_str(", ");
                    }
                    x.write(s, ind);
                }
                s.push(']');
            }
            Json::Obj(m) => {
                s.push_str("{\n");
                for (n, (k, v)) in m.iter().enumerate() {
                    s.push_str(&"  ".repeat(ind + 1));
                    Json::Str(k.clone()).write(s, ind + 1);
                    s.push_str(": ");
                    v.write(s, ind + 1);
                    if n + 1 < m.len() {
                        s.push(',');
                    }
                    s.push('\n');
                }
                s.push_str(&"  ".repeat(ind));
                s.push('}');
            }
        }
    }
}

impl From<f64> for Json {
    fn from(v: f64) -> Self {
        Json::Num(v)
    }
}
impl From<u64> for Json {
    fn from(v: u64) -> Self {
        Json::Num(v as f64)
    }
}
impl From<usize> for Json {
    fn from(v: usize) -> Self {
        Json::Num(v as f64)
    }
}
impl From<bool> for Json {
    fn from(v: bool) -> Self {
        Json::Bool(v)
    }
}
impl From<&str> for Json {
    fn from(v: &str) -> Self {
        Json::Str(v.to_string())
    }
}
impl From<String> for Json {
    fn from(v: String) -> Self {
        Json::Str(v)
    }
}
impl From<Vec<Json>> for Json {
    fn from(v: Vec<Json>) -> Self {
        Json::Arr(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_nested_objects() {
        let j = Json::obj()
            .with("case", "a\"b")
            .with("n", 3usize)
            .with("x", 1.5e-3)
            .with("o", Json::obj().with("ok", true));
        let s = j.to_string_pretty();
        assert!(s.contains("\"case\": \"a\\\"b\""));
        assert!(s.contains("\"n\": 3"));
        assert!(s.contains("\"x\": 0.0015"));
        assert!(s.contains("\"ok\": true"));
    }
}
