//! `summary.json` and `pdfem check`'s report: serde_json values, with a builder for the
//! run loops' summaries (keys in insertion order; non-finite numbers are written as
//! `null`, which is what JSON readers expect of "no value").

pub use serde_json::Value as Json;

/// Building JSON objects key by key.
pub trait JsonExt {
    /// An empty object.
    fn obj() -> Json;
    /// Sets `key` (replacing it if present) and returns self, for chaining.
    fn with(self, key: &str, v: impl Into<Json>) -> Json;
    /// Sets `key` in an object (no effect on other values).
    fn set(&mut self, key: &str, v: impl Into<Json>);
    /// Pretty JSON text with a final newline.
    fn to_string_pretty(&self) -> String;
}

impl JsonExt for Json {
    fn obj() -> Json {
        Json::Object(serde_json::Map::new())
    }

    fn with(mut self, key: &str, v: impl Into<Json>) -> Json {
        JsonExt::set(&mut self, key, v);
        self
    }

    fn set(&mut self, key: &str, v: impl Into<Json>) {
        if let Json::Object(m) = self {
            m.insert(key.to_string(), v.into());
        }
    }

    fn to_string_pretty(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("JSON values always serialise");
        s.push('\n');
        s
    }
}

/// A number, or `null` when it is not finite (serde_json refuses NaN and infinities).
pub fn num(v: f64) -> Json {
    serde_json::Number::from_f64(v).map_or(Json::Null, Json::Number)
}

/// A list of numbers (non-finite ones as `null`).
pub fn nums(v: &[f64]) -> Json {
    Json::Array(v.iter().map(|&x| num(x)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_nested_objects_in_order() {
        let j = Json::obj()
            .with("case", "a\"b")
            .with("n", 3usize)
            .with("x", 1.5e-3)
            .with("bad", num(f64::NAN))
            .with("o", Json::obj().with("ok", true));
        let s = j.to_string_pretty();
        assert!(s.contains("\"case\": \"a\\\"b\""));
        assert!(s.contains("\"n\": 3"));
        assert!(s.contains("\"x\": 0.0015"));
        assert!(s.contains("\"bad\": null"));
        assert!(s.contains("\"ok\": true"));
        assert!(s.find("\"case\"") < s.find("\"n\""), "insertion order");
        let back: Json = serde_json::from_str(&s).unwrap();
        assert_eq!(back["o"]["ok"], Json::Bool(true));
    }
}
