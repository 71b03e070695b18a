//! How the PD points sit in their cells: at the centres (the regular lattice) or moved
//! from them by a seeded random offset (the perturbed arrangement, which has no
//! preferred bond directions).
//!
//! A perturbed point keeps its slot: the slabs, halos, FEM layer and bond bits work as
//! on the regular lattice, and only the bond vectors, lengths and weights become per
//! bond (crate::pd::BondSystem). Each point's offset is a function of the seed and of
//! its cell's index inside the body's box alone, never of the order the points are
//! visited in, so the same seed gives the same points on any thread or rank count.

/// Default largest offset of a perturbed point from its cell centre, in spacings. A
/// quarter spacing keeps any two points at least Δ/2 apart (no near-coincident pair
/// whose bond would be far stiffer than the rest, which would cut the stable time step)
/// while it moves every bond direction by up to ±0.25 rad at the nearest neighbours,
/// the size of perturbation that the studies in docs/validation.md show removes the
/// lattice's preferred crack directions.
pub const DEFAULT_PERTURBATION: f64 = 0.25;

/// The largest perturbation accepted, in spacings: beyond Δ/2 two points can swap
/// cells, and the cell-centred FEM layer and node sets would no longer say which point
/// is which.
pub const MAX_PERTURBATION: f64 = 0.45;

/// Where the PD points sit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Arrangement {
    /// At the cell centres (the default, and the only arrangement before 2026-12).
    Regular,
    /// Each PD point moved from its cell centre by a uniform random offset in the ball of
    /// radius `amplitude · Δ`; FEM nodes stay at their centres.
    Perturbed {
        /// Largest offset, in spacings (0 < amplitude ≤ [`MAX_PERTURBATION`]).
        amplitude: f64,
        /// The seed: the same seed gives the same points.
        seed: u64,
    },
}

impl Arrangement {
    /// The name as a case file writes it (`lattice.arrangement`).
    pub fn name(&self) -> &'static str {
        match self {
            Arrangement::Regular => "regular",
            Arrangement::Perturbed { .. } => "perturbed",
        }
    }

    /// Whether the points are off their cell centres.
    pub fn is_irregular(&self) -> bool {
        !matches!(self, Arrangement::Regular)
    }

    /// The farthest a point moves from its cell centre (m).
    pub fn max_offset(&self, spacing: f64) -> f64 {
        match self {
            Arrangement::Regular => 0.0,
            Arrangement::Perturbed { amplitude, .. } => amplitude * spacing,
        }
    }

    /// The offset (m) of the point of the cell with index `cell` (0-based inside the
    /// body's box, `cells` per axis) for a lattice of spacing `spacing`: uniform in
    /// the ball of radius `amplitude · Δ`, drawn by rejection from a counter-based
    /// hash of (seed, cell, attempt).
    pub fn offset<const D: usize>(
        &self,
        cell: [usize; D],
        cells: [usize; D],
        spacing: f64,
    ) -> [f64; D] {
        let Arrangement::Perturbed { amplitude, seed } = *self else {
            return [0.0; D];
        };
        let mut linear = 0u64;
        for d in (0..D).rev() {
            linear = linear * cells[d] as u64 + cell[d] as u64;
        }
        let radius = amplitude * spacing;
        for attempt in 0u64.. {
            let mut v = [0.0; D];
            let mut r2 = 0.0;
            for (d, x) in v.iter_mut().enumerate() {
                let h = mix(seed
                    ^ mix(linear.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ mix(attempt * 8 + d as u64)));
                // 53 random bits to a double in [-1, 1).
                *x = (h >> 11) as f64 * (2.0 / (1u64 << 53) as f64) - 1.0;
                r2 += *x * *x;
            }
            if r2 <= 1.0 {
                return std::array::from_fn(|d| v[d] * radius);
            }
        }
        unreachable!("a uniform point in the cube lands in the ball with probability ≥ 0.52")
    }
}

/// SplitMix64's finaliser: a bijection of u64 whose output bits each depend on every
/// input bit.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_are_seeded_bounded_and_unbiased() {
        let a = Arrangement::Perturbed {
            amplitude: 0.25,
            seed: 7,
        };
        let b = Arrangement::Perturbed {
            amplitude: 0.25,
            seed: 8,
        };
        let cells = [100, 100];
        let (mut sum, mut sq, mut differ) = ([0.0; 2], [0.0; 2], 0);
        for j in 0..100 {
            for i in 0..100 {
                let o = a.offset([i, j], cells, 2.0);
                assert_eq!(o, a.offset([i, j], cells, 2.0), "same seed, same point");
                assert!((o[0] * o[0] + o[1] * o[1]).sqrt() <= 0.5 + 1e-15);
                differ += (o != b.offset([i, j], cells, 2.0)) as usize;
                for d in 0..2 {
                    sum[d] += o[d];
                    sq[d] += o[d] * o[d];
                }
            }
        }
        assert_eq!(differ, 10_000, "another seed moves every point");
        // Uniform in a disc of radius R: mean 0, E[x²] = R²/4 = 1/16. Over 10⁴ points
        // the mean's standard error is 0.25/100 and E[x²]'s about 0.0006.
        for d in 0..2 {
            assert!((sum[d] / 1e4).abs() < 0.01, "mean {}", sum[d] / 1e4);
            assert!(
                (sq[d] / 1e4 - 1.0 / 16.0).abs() < 0.003,
                "E[x²] {}",
                sq[d] / 1e4
            );
        }
        assert_eq!(Arrangement::Regular.offset([3, 4], cells, 1.0), [0.0; 2]);
    }
}
