use serde::{Deserialize, Serialize};

/// Shape of the micromodulus `c(ξ) = c0 · g(ξ)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kernel {
    /// g = 1: the classic prototype microelastic brittle (PMB) material.
    Constant,
    /// g = 1 − (ξ/δ)⁴, zero at and beyond δ: the paper's long-range kernel.
    LongRange,
}

impl Kernel {
    /// g(|ξ|) for bond length `length` (m) and horizon `horizon` (m). The long-range
    /// kernel is clamped at zero: taken literally it is negative for the partial-volume
    /// bonds just outside δ, which would make them push instead of pull.
    pub fn shape(self, length: f64, horizon: f64) -> f64 {
        match self {
            Kernel::Constant => 1.0,
            Kernel::LongRange => {
                let r = length / horizon;
                (1.0 - r * r * r * r).max(0.0)
            }
        }
    }

    /// Name as written in case files.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Constant => "constant",
            Kernel::LongRange => "long-range",
        }
    }
}
