/// The evolving state of a run: everything a checkpoint must hold besides bond bits.
#[derive(Clone, Debug, PartialEq)]
pub struct State<const D: usize> {
    /// Displacement per axis and slot (m).
    pub u: [Vec<f64>; D],
    /// Velocity per axis and slot (m/s).
    pub v: [Vec<f64>; D],
    /// Acceleration per axis and slot (m/s²).
    pub a: [Vec<f64>; D],
    /// Internal force per axis and slot (N), at the current displacement.
    pub f_int: [Vec<f64>; D],
    /// External force per axis and slot (N), at the current time.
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
            a: z(),
            f_int: z(),
            f_ext: z(),
            time: 0.0,
            step: 0,
        }
    }
}
