//! What a run measures: energies, external work, broken bonds, reactions, probes.

pub mod crack;
pub mod crack_paths;

use crate::coupling::Model;
use crate::distributed::Part;
use crate::lattice::NodeKind;
use crate::solver::{Explicit, State};

/// Kinetic energy Σ ½ m |v|² (J).
pub fn kinetic_energy<const D: usize>(model: &Model<D>, s: &State<D>) -> f64 {
    if let Some(g) = &model.graded {
        return 0.5 * model.node_mass() * weighted_speeds(g, s);
    }
    kinetic_energy_in(model, s, None)
}

/// [`kinetic_energy`] (J) of a model on one process (`None`) or split across ranks,
/// each holding `part`: `Σ |v|²` per lattice row, the rows added exactly
/// (crate::distributed::row_exact_sums), so the same bits for any thread count, rank
/// count or split. Collective; uniform masses only (graded FEM runs on one process).
pub fn kinetic_energy_in<const D: usize>(
    model: &Model<D>,
    s: &State<D>,
    part: Option<&Part>,
) -> f64 {
    let mut sum = speed_sums(model, s, part);
    crate::distributed::reduce_exact(part, std::slice::from_mut(&mut sum), &mut []);
    0.5 * model.node_mass() * sum.value()
}

/// `Σ |v|²` over this process's rows (m²/s²), not yet joined across ranks.
pub fn speed_sums<const D: usize>(
    model: &Model<D>,
    s: &State<D>,
    part: Option<&Part>,
) -> crate::numeric::ExactSum {
    own_dot_sum(model, part, &s.v, &s.v)
}

/// `Σ a·b` over this process's rows, node by node, added exactly so that the split does
/// not change the bits.
fn own_dot_sum<const D: usize>(
    model: &Model<D>,
    part: Option<&Part>,
    a: &[Vec<f64>; D],
    b: &[Vec<f64>; D],
) -> crate::numeric::ExactSum {
    let row_len = model.grid.row_len();
    let rows = crate::distributed::own_rows(part, model.slots(), row_len);
    let dot = |_, i: usize| (0..D).map(|d| a[d][i] * b[d][i]).sum::<f64>();
    crate::distributed::row_exact_sums(&rows, row_len, 1, dot).remove(0)
}

/// `Σ m_i/m |v_i|²` over a graded mesh's unknowns, in slot order (m²/s²; m the
/// lattice node's mass): graded FEM runs on one process, and the covered slots, most
/// of the lattice, carry no mass.
fn weighted_speeds<const D: usize>(g: &crate::fem::GradedMesh<D>, s: &State<D>) -> f64 {
    let w = g.mass_factors();
    g.unknowns()
        .iter()
        .map(|&i| w[i] * (0..D).map(|d| s.v[d][i] * s.v[d][i]).sum::<f64>())
        .sum()
}

/// Kinetic energy of the leapfrog scheme (J): `½ m v_{n−½}·v_{n+½}`, computed as
/// `½ m (|v_n|² − (Δt/2)² |a_n|²)` with `a = f/m` on the components listed free in
/// `constrained`. With the elastic energy at `u_n` it is the quantity that
/// central-difference time stepping conserves exactly for a linear system, so its
/// sum shows the integrator's real drift, free of the O((ωΔt)²) oscillation that the
/// full-step kinetic energy carries.
pub fn kinetic_energy_leapfrog<const D: usize>(
    model: &Model<D>,
    s: &State<D>,
    dt: f64,
    constrained: &[Vec<bool>; D],
) -> f64 {
    let m = model.node_mass();
    let h2 = 0.25 * dt * dt / (m * m);
    let w = model.mass_factors();
    let mut sum = 0.0;
    for d in 0..D {
        for i in 0..s.v[d].len() {
            let f = if constrained[d][i] {
                0.0
            } else {
                s.force(d, i)
            };
            sum += match w {
                None => s.v[d][i] * s.v[d][i] - h2 * f * f,
                Some(w) if w[i] > 0.0 => w[i] * s.v[d][i] * s.v[d][i] - h2 * f * f / w[i],
                Some(_) => 0.0,
            };
        }
    }
    0.5 * m * sum
}

/// Elastic energy (J): the intact bonds' energy plus ½ uᵀKu of every element.
pub fn elastic_energy<const D: usize>(model: &Model<D>, s: &State<D>) -> f64 {
    model.pd_energy(&s.u) + element_energy(model, &s.u, |_| 1.0) + model.graded_energy(&s.u)
}

/// `Σ_e w(e) ½ u_eᵀ K u_e` (J) over the elements, `e` an element's lowest-corner slot.
fn element_energy<const D: usize>(
    model: &Model<D>,
    u: &[Vec<f64>; D],
    w: impl Fn(usize) -> f64 + Sync + Send,
) -> f64 {
    if model.fem.count == 0 {
        return 0.0;
    }
    let term = element_term(model, u, w);
    crate::numeric::sum_by(model.fem.has_element.len(), term)
}

/// `w(b) ½ u_eᵀ K u_e` (J) of element `b` (its lowest-corner slot); 0 where there is
/// none.
fn element_term<'a, const D: usize>(
    model: &'a Model<D>,
    u: &'a [Vec<f64>; D],
    w: impl Fn(usize) -> f64 + Sync + Send + 'a,
) -> impl Fn(usize) -> f64 + Sync + Send + 'a {
    let fem = &model.fem;
    let k = &fem.element.stiffness;
    let n = fem.element.dofs();
    move |b| {
        if !fem.has_element[b] {
            return 0.0;
        }
        // On the stack for the usual elements (a quad4's 8, a hex8's 24 values): this
        // runs once per element for every history row.
        let (mut stack, mut heap) = ([0.0f64; 24], Vec::new());
        let ue: &mut [f64] = if n <= stack.len() {
            &mut stack[..n]
        } else {
            heap.resize(n, 0.0);
            &mut heap
        };
        let corners = fem.corner_delta.iter();
        for (c, &dd) in ue.chunks_mut(D).zip(corners) {
            for (d, x) in c.iter_mut().enumerate() {
                *x = u[d][(b as isize + dd) as usize];
            }
        }
        let mut e = 0.0;
        for i in 0..n {
            for j in 0..n {
                e += ue[i] * k[i * n + j] * ue[j];
            }
        }
        0.5 * e * w(b)
    }
}

/// Power (W) delivered by the external loads and the supports, less the part that
/// accelerates the prescribed components themselves: `Σ f_ext·v` on the free
/// components plus `Σ −f_int·v` on the prescribed ones. The support reaction is
/// `R = m a − f_int − f_ext`; its `m a·v` part is exactly the rate of change of the
/// prescribed components' kinetic energy ([`prescribed_kinetic_energy`]), which the
/// run adds back exactly instead of integrating it (a trapezoid doubles it in the
/// first step of a smooth ramp). Costs O(constrained + loaded nodes), not O(N).
pub fn external_power<const D: usize>(solver: &Explicit<D>, model: &Model<D>, s: &State<D>) -> f64 {
    let _ = model;
    external_power_sum(solver, s).value()
}

/// The terms of [`external_power`], each rounded as a product and added exactly: the
/// prescribed components' `−f_int·v` and the free loaded ones' `f_ext·v`, over the
/// lists the solver holds. A rank of a split run holds its own nodes' entries only
/// (simulation::explicit), and the ranks' sums join exactly, so the power is the same
/// bits on any rank count and no rank holds or sends the whole model's lists.
pub fn external_power_sum<const D: usize>(
    solver: &Explicit<D>,
    s: &State<D>,
) -> crate::numeric::ExactSum {
    let mut p = crate::numeric::ExactSum::new();
    for c in &solver.loading.constraints {
        let (_, vel, _) = c.at(s.time);
        if vel == 0.0 {
            continue;
        }
        for &i in &c.slots {
            p.add(-(s.f_int[c.axis][i] * vel));
        }
    }
    for l in &solver.loading.loads {
        let r = l.ramp.value(s.time);
        for &(i, f) in &l.forces {
            for d in 0..D {
                if !solver.is_constrained(d, i) {
                    p.add(r * f[d] * s.v[d][i]);
                }
            }
        }
    }
    p
}

/// Kinetic energy (J) of the prescribed components, `½ m Σ v²` over them.
pub fn prescribed_kinetic_energy<const D: usize>(
    solver: &Explicit<D>,
    model: &Model<D>,
    s: &State<D>,
) -> f64 {
    0.5 * model.node_mass() * prescribed_speed_sum(solver, model, s).value()
}

/// `Σ (m_i/m) v²` over the prescribed components this process holds, axis by axis, added
/// exactly (m²/s²): the sum [`prescribed_kinetic_energy`] scales, which the ranks of a
/// split run each take over their own nodes and join exactly.
pub fn prescribed_speed_sum<const D: usize>(
    solver: &Explicit<D>,
    model: &Model<D>,
    s: &State<D>,
) -> crate::numeric::ExactSum {
    let mut sum = crate::numeric::ExactSum::new();
    add_prescribed_speeds(solver, model, s, 1.0, &mut sum);
    sum
}

/// Adds `sign · (m_i/m) v²` of each prescribed component this process holds to `sum`.
fn add_prescribed_speeds<const D: usize>(
    solver: &Explicit<D>,
    model: &Model<D>,
    s: &State<D>,
    sign: f64,
    sum: &mut crate::numeric::ExactSum,
) {
    let w = model.mass_factors();
    for d in 0..D {
        for &i in &solver.constrained_slots()[d] {
            sum.add(sign * (w.map_or(1.0, |w| w[i]) * s.v[d][i] * s.v[d][i]));
        }
    }
}

/// Reaction force (N) on a node set: the force the supports exert on it, `Σ −f_int`
/// per axis (the inertia of the prescribed nodes left out: it vanishes for constant
/// prescribed velocities and in equilibrium).
pub fn reaction<const D: usize>(s: &State<D>, slots: &[usize]) -> [f64; D] {
    std::array::from_fn(|d| -slots.iter().map(|&i| s.f_int[d][i]).sum::<f64>())
}

/// The force (N) that the nodes `set` exert on all the other nodes under `u`: per
/// other node, its bonds to members of the set (PD points) or its elements' pulls from
/// corners in the set (FEM nodes), summed. In a model where every interaction pulls
/// both its ends equally (pure PD, pure FEM) it is the set's reaction; in the
/// shared-node coupling a PD–FEM bond pulls only its PD end and an element only its
/// FEM corners, and the two differ (docs/model.md §3).
pub fn transmitted_force<const D: usize>(
    model: &Model<D>,
    u: &[Vec<f64>; D],
    set: &[usize],
) -> [f64; D] {
    let (members, around) = transmission(model, set);
    let q = model
        .lps
        .as_ref()
        .map(|d| d.dilatations(&model.bonds, model.fem.cells(), u, false));
    let mut total = [0.0; D];
    for &i in &around {
        let f = pull_of_set(model, u, q.as_deref(), &members, i);
        for d in 0..D {
            total[d] += f[d];
        }
    }
    total
}

/// The sorted, deduplicated members of `set`, and the nodes outside it that a bond or
/// an element joins to a member, in slot order: the terms of [`transmitted_force`].
pub fn transmission<const D: usize>(model: &Model<D>, set: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let mut members: Vec<usize> = set.to_vec();
    members.sort_unstable();
    members.dedup();
    let inside = |j: usize| members.binary_search(&j).is_ok();
    let slots = model.slots() as isize;
    let mut around: Vec<usize> = Vec::new();
    for &j in &members {
        let offsets = model.bonds.stencil.offsets.iter().map(|o| o.delta);
        let block = model.fem.stencil.iter().map(|e| e.0);
        for d in offsets.chain(block) {
            let i = j as isize - d;
            if i >= 0
                && i < slots
                && !inside(i as usize)
                && model.kind[i as usize] != NodeKind::Absent
            {
                around.push(i as usize);
            }
        }
    }
    around.sort_unstable();
    around.dedup();
    (members, around)
}

/// The force (N) on node `i`, outside the set, from the set's sorted `members`: its
/// bonds to them (a PD point, with the dilatations `q` of an LPS model) or its elements'
/// pulls from corners among them (an FEM node). One term of [`transmitted_force`].
pub fn pull_of_set<const D: usize>(
    model: &Model<D>,
    u: &[Vec<f64>; D],
    q: Option<&[f64]>,
    members: &[usize],
    i: usize,
) -> [f64; D] {
    let inside = |j: usize| members.binary_search(&j).is_ok();
    let slots = model.slots() as isize;
    match model.kind[i] {
        NodeKind::Pd => {
            let mut f = [0.0; D];
            for (k, o) in model.bonds.stencil.offsets.iter().enumerate() {
                let j = i as isize + o.delta;
                if j >= 0 && j < slots && inside(j as usize) {
                    let b = model.bond_force(u, q, i, k);
                    for d in 0..D {
                        f[d] += b[d];
                    }
                }
            }
            f
        }
        NodeKind::Fem => model.fem.force_from(i, u, inside),
        NodeKind::Absent => [0.0; D],
    }
}

/// Whether an element joins a member of `set` to a PD point outside it: the grip then
/// meets the PD region directly, through links that the coupling represents twice
/// (an element pulling the FEM corner, a bond pulling the PD point) and differently.
pub fn borders_pd_through_elements<const D: usize>(model: &Model<D>, set: &[usize]) -> bool {
    borders_pd_through_elements_at(model, set, |_| true)
}

/// [`borders_pd_through_elements`], looking at the members `at` takes only: on a rank,
/// those it owns (whose elements its part holds); the answer is then any rank's.
pub fn borders_pd_through_elements_at<const D: usize>(
    model: &Model<D>,
    set: &[usize],
    at: impl Fn(usize) -> bool,
) -> bool {
    let fem = &model.fem;
    let mut members: Vec<usize> = set.to_vec();
    members.sort_unstable();
    let inside = |j: usize| members.binary_search(&j).is_ok();
    set.iter().filter(|&&a| at(a)).any(|&a| {
        fem.corner_delta.iter().any(|&da| {
            let base = a as isize - da;
            base >= 0
                && fem.has_element[base as usize]
                && fem.corner_delta.iter().any(|&db| {
                    let j = (base + db) as usize;
                    !inside(j) && model.kind[j] == NodeKind::Pd
                })
        })
    })
}

/// The reaction (N) reported for a node set: the force the supports put into the body
/// through it. Where every link between the set and the rest is seen alike from both
/// ends (PD–PD bonds, FEM–FEM elements: pure PD, pure FEM, a grip on an FEM row
/// away from the PD region) that is `−Σ f_int` over the set. Where the set meets PD
/// points through elements, the coupling's two views of those links disagree: an
/// element pulls the grip's FEM corner by the interface element's strain, while the
/// load the body actually receives is what its PD points feel, their bonds to the
/// grip. The reaction is then the force the set exerts on the rest in the receivers'
/// own equations ([`transmitted_force`]). docs/model.md §3 shows both against the
/// exact section force.
pub fn reaction_force<const D: usize>(model: &Model<D>, s: &State<D>, set: &[usize]) -> [f64; D] {
    if model.fem.count > 0 && borders_pd_through_elements(model, set) {
        transmitted_force(model, &s.u, set)
    } else {
        reaction(s, set)
    }
}

/// Strain energy (J) with each node owning its share by its own method: a PD point the
/// energy density of its own bonds (half of each bond's energy, as
/// [`crate::pd::BondSystem::energy`] counts), an FEM node `1/2^D` of each of its
/// elements' `½ uᵀKu`. In the shared-node coupling a PD–FEM bond's other half and an
/// element's PD corners' shares belong to no one's equations, and are left out.
pub fn owned_energy<const D: usize>(model: &Model<D>, u: &[Vec<f64>; D]) -> f64 {
    // Neither graded FEM nor the LPS (whose dilatation energy Model::pd_energy adds)
    // runs distributed: their sums need no rows.
    if model.graded.is_some() || model.lps.is_some() {
        let fem_share = |b: usize| fem_share(model, b);
        // A graded element's corners are all FEM nodes: the band keeps PD points away.
        return model.pd_energy(u) + element_energy(model, u, fem_share) + model.graded_energy(u);
    }
    owned_energy_in(model, u, None, model.fem.count > 0)
}

/// The share of element `b` (its lowest-corner slot) that its FEM corners own: their
/// count over the corners ([`owned_energy`]).
fn fem_share<const D: usize>(model: &Model<D>, b: usize) -> f64 {
    let fem = &model.fem;
    let fem_corners = fem
        .corner_delta
        .iter()
        .filter(|&&dd| model.kind[(b as isize + dd) as usize] == NodeKind::Fem)
        .count();
    fem_corners as f64 / fem.corner_delta.len() as f64
}

/// [`owned_energy`] (J) of a model on one process (`None`) or split across ranks, each
/// holding `part`; `elements`: whether the whole model has FEM elements (a part may
/// hold none). The bonds' energy and the elements' (each by its lowest-corner slot)
/// are summed per lattice row and the rows added exactly, so the same bits on any
/// rank count and split. Collective; bond-based models without graded FEM (what runs
/// distributed).
pub fn owned_energy_in<const D: usize>(
    model: &Model<D>,
    u: &[Vec<f64>; D],
    part: Option<&Part>,
    elements: bool,
) -> f64 {
    let row_len = model.grid.row_len();
    let rows = crate::distributed::own_rows(part, model.slots(), row_len);
    let mut sums = vec![crate::numeric::ExactSum::new(); 2];
    for r in &rows {
        for t in model.bonds.energy_rows(u, r.clone()) {
            sums[0].add(t);
        }
    }
    if elements {
        let term = element_term(model, u, |b: usize| fem_share(model, b));
        sums[1] = crate::distributed::row_exact_sums(&rows, row_len, 1, |_, b| term(b)).remove(0);
    }
    crate::distributed::reduce_exact(part, &mut sums, &mut []);
    // As Model::pd_energy adds a bond-based model's (zero) dilatation energy.
    let pd = sums[0].value() + 0.0;
    let el = if elements { sums[1].value() } else { 0.0 };
    pd + el
}

/// Power (W) the internal forces take out of the motion, `−Σ f_int·v` over every node:
/// its integral is the energy stored in and dissipated by the body (strain energy plus
/// fracture), for any coupling, conservative or not. Summed per lattice row, the rows
/// added exactly ([`internal_power_sums`]): the same bits on any rank count and split.
pub fn internal_power<const D: usize>(model: &Model<D>, s: &State<D>) -> f64 {
    if let Some(g) = &model.graded {
        // Over the unknowns only, in slot order (graded FEM runs on one process): the
        // covered slots, most of the lattice, carry no force.
        let sum: f64 = g
            .unknowns()
            .iter()
            .map(|&i| (0..D).map(|d| s.f_int[d][i] * s.v[d][i]).sum::<f64>())
            .sum();
        return -sum;
    }
    -internal_power_sums(model, s, None).value()
}

/// `Σ f_int·v` over this process's rows (the sum [`internal_power`] negates), not yet
/// joined across ranks (crate::distributed::reduce_exact).
pub fn internal_power_sums<const D: usize>(
    model: &Model<D>,
    s: &State<D>,
    part: Option<&Part>,
) -> crate::numeric::ExactSum {
    own_dot_sum(model, part, &s.f_int, &s.v)
}

/// Power (W) dissipated by mass-proportional damping, `α m Σ |v|²` over the free
/// components (the kick applies no damping to prescribed ones).
pub fn damping_power<const D: usize>(solver: &Explicit<D>, model: &Model<D>, s: &State<D>) -> f64 {
    if solver.damping == 0.0 {
        return 0.0;
    }
    if let Some(g) = &model.graded {
        let fixed = prescribed_speed_sum(solver, model, s).value();
        return damping_power_of(solver, model, weighted_speeds(g, s) - fixed);
    }
    damping_power_of(
        solver,
        model,
        free_speed_sums(solver, model, s, None).value(),
    )
}

/// `Σ |v|²` over this process's free components (m²/s²), added exactly: every node's
/// speed less the prescribed components' ([`prescribed_speed_sum`]), whose velocities
/// the kick does not damp.
pub fn free_speed_sums<const D: usize>(
    solver: &Explicit<D>,
    model: &Model<D>,
    s: &State<D>,
    part: Option<&Part>,
) -> crate::numeric::ExactSum {
    let mut sum = speed_sums(model, s, part);
    add_prescribed_speeds(solver, model, s, -1.0, &mut sum);
    sum
}

/// [`damping_power`] from `Σ |v|²` over the free components (`free`, m²/s²).
pub fn damping_power_of<const D: usize>(solver: &Explicit<D>, model: &Model<D>, free: f64) -> f64 {
    if solver.damping == 0.0 {
        return 0.0;
    }
    solver.damping * model.node_mass() * free
}

/// The energy ledger of an explicit run: external work, the energy the body took in
/// (internal work), and what damping dissipated, each integrated step by step.
/// `KE₀ + W_ext = KE + W_int + D_damp` holds for every force field to the integrator's
/// O(Δt²) error, so its relative error measures the run's numerical health: a time
/// step above the stable limit, or a blow-up, breaks it by orders of magnitude.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EnergyLedger {
    /// External work (J).
    pub external: WorkMeter,
    /// Internal work (J): strain energy plus fracture dissipation.
    pub internal: WorkMeter,
    /// Damping dissipation (J).
    pub damping: WorkMeter,
    /// Kinetic energy at the start (J): prescribed and initial velocities start at
    /// once, so the body may move before any work is done.
    pub initial_kinetic: f64,
    /// Kinetic energy of the prescribed components at the start (J).
    pub initial_prescribed_kinetic: f64,
    /// Largest of `|W_ext|`, `KE + |W_int| + D` seen so far (J): the scale of the
    /// relative error, so that the quiet start of a run does not divide by zero.
    pub scale: f64,
}

impl EnergyLedger {
    /// External work done so far (J), given the prescribed components' kinetic energy
    /// `ke_prescribed` (J) now: the integrated power plus the exact work that went into
    /// accelerating the prescribed components.
    pub fn external_work(&self, ke_prescribed: f64) -> f64 {
        self.external.work + ke_prescribed - self.initial_prescribed_kinetic
    }

    /// The relative balance error `|KE₀ + W_ext − KE − W_int − D| / scale` with kinetic
    /// energy `ke` and that of the prescribed components `ke_prescribed` (J); 0 while
    /// nothing has moved.
    pub fn relative_error(&mut self, ke: f64, ke_prescribed: f64) -> f64 {
        let w = self.external_work(ke_prescribed);
        let held = ke + self.internal.work.abs() + self.damping.work;
        let given = self.initial_kinetic + w.abs();
        self.scale = self.scale.max(given).max(held);
        if self.scale > 0.0 {
            (self.initial_kinetic + w - ke - self.internal.work - self.damping.work).abs()
                / self.scale
        } else {
            0.0
        }
    }
}

/// Integrates the external power over time with the trapezoid rule.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorkMeter {
    /// Work done so far (J).
    pub work: f64,
    /// Power at the last step (W).
    pub last_power: f64,
}

impl WorkMeter {
    /// Starts from the power at the initial state.
    pub fn start(power: f64) -> Self {
        Self {
            work: 0.0,
            last_power: power,
        }
    }

    /// Adds one step of length `dt` (s) ending at `power` (W).
    pub fn advance(&mut self, power: f64, dt: f64) {
        self.work += 0.5 * (self.last_power + power) * dt;
        self.last_power = power;
    }
}
