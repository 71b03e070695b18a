//! The state a solver advances: displacements, velocities, forces, time.

/// The evolving state of a run: everything a checkpoint must hold besides bond bits.
///
/// Accelerations are not stored: `a = (f_int + f_ext)/m` on free components and the
/// prescribed acceleration on constrained ones, so memory per node stays at three
/// vectors (four with external loads).
#[derive(Clone, Debug, PartialEq)]
pub struct State<const D: usize> {
    /// Displacement per axis and slot (m).
    pub u: [Vec<f64>; D],
    /// Velocity per axis and slot (m/s).
    pub v: [Vec<f64>; D],
    /// Internal force per axis and slot (N), at the current displacement.
    pub f_int: [Vec<f64>; D],
    /// External force per axis and slot (N), at the current time; empty vectors when
    /// the run has no external loads.
    pub f_ext: [Vec<f64>; D],
    /// Time (s).
    pub time: f64,
    /// Steps taken.
    pub step: u64,
}

impl<const D: usize> State<D> {
    /// At rest, undeformed, at t = 0.
    pub fn at_rest(slots: usize) -> Self {
        let z = || std::array::from_fn(|_| vec![0.0; slots]);
        Self {
            u: z(),
            v: z(),
            f_int: z(),
            f_ext: std::array::from_fn(|_| Vec::new()),
            time: 0.0,
            step: 0,
        }
    }

    /// Total force on component `d` of slot `i` (N).
    #[inline]
    pub fn force(&self, d: usize, i: usize) -> f64 {
        self.f_int[d][i] + self.f_ext[d].get(i).copied().unwrap_or(0.0)
    }
}
