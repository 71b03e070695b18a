//! Errors a user can meet: each names the input at fault and how to fix it.

use std::fmt;

/// An input that cannot make a model: names the key, the problem and a fix.
#[derive(Clone, Debug, PartialEq)]
pub struct InputError {
    /// Dotted key path of the offending input, e.g. `material.poisson_ratio`.
    pub key: String,
    /// What is wrong.
    pub problem: String,
    /// How to fix it.
    pub hint: String,
}

impl InputError {
    /// A new error.
    pub fn new(
        key: impl Into<String>,
        problem: impl Into<String>,
        hint: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            problem: problem.into(),
            hint: hint.into(),
        }
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}`: {}", self.key, self.problem)?;
        if !self.hint.is_empty() {
            write!(f, "\n  hint: {}", self.hint)?;
        }
        Ok(())
    }
}

impl std::error::Error for InputError {}
