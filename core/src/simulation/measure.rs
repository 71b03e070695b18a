//! What an explicit run's history rows and end of run measure, on one process or
//! across ranks that each hold only their part of the model
//! (crate::coupling::Model::build_part). On one process every method is the plain
//! computation of crate::observe. On several ranks each rank measures its own nodes,
//! and the pieces are put together in the one-process order: sums keep their
//! summation trees (chunks, lattice rows, node lists), counts and maxima are exact in
//! any order, and what only rank 0 reads (the node-set values, the pictures' fields)
//! is gathered there alone; the crack tracker gathers its cracked points itself
//! (simulation::crack_watch). So a row is the same
//! bits on any rank count, and no rank holds the whole model.
//!
//! Every method is collective on several ranks: all ranks call it, in the same order.
//! A value marked "on rank 0" is meaningless elsewhere.

use super::ranks::in_runs;
use crate::case::build::Observer;
use crate::coupling::Model;
use crate::distributed::{ops, Part};
use crate::lattice::NodeKind;
use crate::observe;
use crate::solver::{Explicit, State};
use std::ops::Range;

/// The measuring side of a run, built once at its start.
pub(super) struct Measure<'a> {
    part: Option<&'a Part>,
    /// Whether the whole model has FEM elements (a part may hold none).
    elements: bool,
    /// Elements of the whole model.
    pub element_count: usize,
    /// Per observer: a reaction taken as the set's transmitted force
    /// (crate::observe::reaction_force), decided over the whole model.
    transmits: Vec<bool>,
    /// Nodes each rank owns.
    nodes_per_rank: Vec<usize>,
}

impl<'a> Measure<'a> {
    /// Collective.
    pub(super) fn new<const D: usize>(
        model: &Model<D>,
        part: Option<&'a Part>,
        observers: &[Observer],
    ) -> Self {
        let own = own_runs(model, part);
        let mut counts = [own
            .iter()
            .map(|r| {
                model.fem.has_element[r.clone()]
                    .iter()
                    .filter(|&&h| h)
                    .count()
            })
            .sum::<usize>() as f64];
        if part.is_some() {
            // Exact: integers below 2^53.
            ops::all_sum(&mut counts);
        }
        let element_count = match part {
            None => model.element_count(),
            Some(_) => counts[0] as usize,
        };
        let elements = match part {
            None => model.fem.count > 0,
            Some(_) => element_count > 0,
        };
        let mut transmits: Vec<f64> = observers
            .iter()
            .map(|o| match o {
                Observer::Reaction { slots, .. } if elements => {
                    let at = |i: usize| in_runs(&own, i);
                    observe::borders_pd_through_elements_at(model, slots, at) as u8 as f64
                }
                _ => 0.0,
            })
            .collect();
        if part.is_some() {
            ops::all_max(&mut transmits);
        }
        let nodes_per_rank = match part {
            None => vec![model.nodes().count()],
            Some(p) => (0..p.dec.ranks)
                .map(|r| {
                    let runs = p.dec.owned_runs(r);
                    runs.into_iter().map(|o| nodes_in(model, o)).sum()
                })
                .collect(),
        };
        Self {
            part,
            elements,
            element_count,
            transmits: transmits.iter().map(|&t| t != 0.0).collect(),
            nodes_per_rank,
        }
    }

    fn own<const D: usize>(&self, model: &Model<D>) -> Vec<Range<usize>> {
        own_runs(model, self.part)
    }

    /// This process's slots in order: its own runs' on several ranks.
    fn own_slots<const D: usize>(&self, model: &Model<D>) -> impl Iterator<Item = usize> {
        self.own(model).into_iter().flatten()
    }

    /// Intact (node, offset) bonds of the whole model.
    pub(super) fn intact<const D: usize>(&self, model: &Model<D>) -> u64 {
        match self.part {
            None => model.bonds.state.count_intact(),
            Some(_) => {
                let state = &model.bonds.state;
                let n: u64 = self
                    .own(model)
                    .into_iter()
                    .map(|r| state.count_intact_in(r))
                    .sum();
                let mut v = [n as f64];
                ops::all_sum(&mut v);
                v[0] as u64
            }
        }
    }

    /// Bonds broken since the start, `initial` intact then (Model::broken_bonds).
    pub(super) fn broken<const D: usize>(&self, model: &Model<D>, initial: u64) -> u64 {
        match self.part {
            None => model.broken_bonds(initial),
            Some(_) => initial.saturating_sub(self.intact(model)),
        }
    }

    /// The largest damage over the model; `damage` is Model::damage.
    pub(super) fn max_damage<const D: usize>(&self, model: &Model<D>, damage: &[f64]) -> f64 {
        let mut v = [self.own_slots(model).map(|i| damage[i]).fold(0.0, f64::max)];
        if self.part.is_some() {
            ops::all_max(&mut v);
        }
        v[0]
    }

    /// Kinetic energy (J).
    pub(super) fn kinetic<const D: usize>(&self, model: &Model<D>, s: &State<D>) -> f64 {
        match self.part {
            None => observe::kinetic_energy(model, s),
            Some(p) => observe::kinetic_energy_in(model, s, Some(p)),
        }
    }

    /// Strain energy with each node owning its share (J), crate::observe::owned_energy.
    pub(super) fn owned_energy<const D: usize>(&self, model: &Model<D>, u: &[Vec<f64>; D]) -> f64 {
        match self.part {
            None => observe::owned_energy(model, u),
            Some(p) => observe::owned_energy_in(model, u, Some(p), self.elements),
        }
    }

    /// Energy of the bonds broken since `reference` (J), BondSystem::broken_energy.
    pub(super) fn broken_energy<const D: usize>(
        &self,
        model: &Model<D>,
        reference: &crate::pd::BondState,
    ) -> f64 {
        let b = &model.bonds;
        match self.part {
            None => b.broken_energy(reference),
            Some(p) => {
                crate::distributed::row_sum(Some(p), model.slots(), model.grid.row_len(), |rows| {
                    b.broken_energy_rows(reference, rows)
                })
            }
        }
    }

    /// Kinetic energy of the prescribed components (J): each rank's own components,
    /// added exactly (crate::observe::prescribed_speed_sum), on every rank.
    pub(super) fn prescribed_kinetic<const D: usize>(
        &self,
        solver: &Explicit<D>,
        model: &Model<D>,
        s: &State<D>,
    ) -> f64 {
        let mut sum = [observe::prescribed_speed_sum(solver, model, s)];
        crate::distributed::reduce_exact(self.part, &mut sum, &mut []);
        0.5 * model.node_mass() * sum[0].value()
    }

    /// The observers' columns of a history row (outputs::observer_values), on rank 0.
    pub(super) fn observer_values<const D: usize>(
        &self,
        observers: &[Observer],
        model: &Model<D>,
        s: &State<D>,
    ) -> Vec<f64> {
        if self.part.is_none() {
            return super::outputs::observer_values(observers, model, s);
        }
        let mut row = Vec::new();
        for (o, &transmits) in observers.iter().zip(&self.transmits) {
            match o {
                Observer::Reaction { slots, .. } => {
                    let force: [f64; D] = if transmits {
                        let (members, around) = observe::transmission(model, slots);
                        let terms = self.values_at(model, &around, D, |i, out| {
                            out.extend(observe::pull_of_set(model, &s.u, None, &members, i))
                        });
                        let mut total = [0.0; D];
                        for f in terms.chunks(D) {
                            for d in 0..D {
                                total[d] += f[d];
                            }
                        }
                        total
                    } else {
                        let f = self.values_at(model, slots, D, |i, out| {
                            out.extend((0..D).map(|d| s.f_int[d][i]))
                        });
                        std::array::from_fn(|d| -f.iter().skip(d).step_by(D).copied().sum::<f64>())
                    };
                    row.extend(force);
                    let u = self.values_at(model, slots, D, |i, out| {
                        out.extend((0..D).map(|d| s.u[d][i]))
                    });
                    row.extend((0..D).map(|d| {
                        u.iter().skip(d).step_by(D).copied().sum::<f64>() / slots.len() as f64
                    }));
                }
                Observer::Probe { slot, .. } => {
                    row.extend(self.values_at(model, &[*slot], D, |i, out| {
                        out.extend((0..D).map(|d| s.u[d][i]))
                    }))
                }
            }
        }
        row
    }

    /// The errors against the case's analytical reference (outputs::reference_errors),
    /// on rank 0: every rank scans its own nodes in slot order, and rank 0 joins the
    /// scans in rank order, which is slot order. Maxima, so the same bits.
    pub(super) fn reference_errors<const D: usize>(
        &self,
        case: &crate::case::CaseSpec,
        model: &Model<D>,
        u: &[Vec<f64>; D],
        rigid_free: bool,
    ) -> Result<Option<super::summary::ReferenceErrors>, crate::InputError> {
        use super::outputs::{reference_scale, ReferenceScan};
        let Some(p) = self.part else {
            return super::outputs::reference_errors(case, model, u, rigid_free);
        };
        let Some(exact) = super::outputs::exact_field::<D>(case, model)? else {
            return Ok(None);
        };
        let nodes = || {
            self.own_slots(model)
                .filter(|&i| model.kind[i] != NodeKind::Absent)
        };
        let position = |i| model.position(i);
        let mut scale = [reference_scale(&position, &exact, nodes())];
        ops::all_max(&mut scale);
        let scan = ReferenceScan::of(&position, u, (&exact, scale[0]), nodes());
        // Per rank: the D largest errors, their slots (−1: none), and the two maxima;
        // slots are integers below 2^53, exact in a double. Joined by error, then slot.
        let mut local: Vec<f64> = scan.max_rel.to_vec();
        local.extend(scan.at.iter().map(|a| a.map_or(-1.0, |i| i as f64)));
        local.extend([scan.max_diff, scan.max_exact]);
        let all = ops::gather_root(&local, &vec![2 * D + 2; p.dec.ranks]);
        if !p.is_root() {
            return Ok(None);
        }
        let joined = all
            .chunks(2 * D + 2)
            .map(|c| ReferenceScan::<D> {
                max_rel: std::array::from_fn(|d| c[d]),
                at: std::array::from_fn(|d| (c[D + d] >= 0.0).then_some(c[D + d] as usize)),
                max_diff: c[2 * D],
                max_exact: c[2 * D + 1],
            })
            .reduce(|a, b| a.then(&b))
            .expect("one scan a rank");
        Ok(Some(joined.errors(&position)))
    }

    /// The fastest node's slot (the last of equals in slot order, as `max_by` picks),
    /// on rank 0.
    pub(super) fn fastest<const D: usize>(&self, model: &Model<D>, s: &State<D>) -> usize {
        let speed = |i: usize| (0..D).map(|d| s.v[d][i] * s.v[d][i]).sum::<f64>();
        let own = self.own(model);
        let best = model
            .nodes()
            .filter(|&i| in_runs(&own, i))
            .max_by(|&a, &b| speed(a).total_cmp(&speed(b)));
        let Some(p) = self.part else {
            return best.unwrap_or(0);
        };
        let mine = match best {
            Some(i) => [1.0, speed(i), i as f64],
            None => [0.0, 0.0, 0.0],
        };
        let all = ops::gather_vec(&mine, &vec![3; p.dec.ranks]);
        // Equal speeds: the highest slot, whatever the ranks' order.
        all.chunks(3)
            .filter(|c| c[0] != 0.0)
            .max_by(|a, b| a[1].total_cmp(&b[1]).then(a[2].total_cmp(&b[2])))
            .map_or(0, |c| c[2] as usize)
    }

    /// The first slot (axis by axis, as Explicit::check looks) whose displacement or
    /// velocity is not finite, on every rank.
    pub(super) fn first_non_finite<const D: usize>(
        &self,
        model: &Model<D>,
        s: &State<D>,
    ) -> Option<usize> {
        // Per axis the smallest bad slot, negated so that a maximum finds it.
        let mut worst: Vec<f64> = (0..D)
            .map(|d| {
                self.own_slots(model)
                    .find(|&i| !s.u[d][i].is_finite() || !s.v[d][i].is_finite())
                    .map_or(f64::NEG_INFINITY, |i| -(i as f64))
            })
            .collect();
        if self.part.is_some() {
            ops::all_max(&mut worst);
        }
        worst.iter().find(|w| w.is_finite()).map(|w| (-w) as usize)
    }

    /// `k` values per slot of `slots` (`f(i, out)` pushes slot `i`'s), in the list's
    /// order, on rank 0: each rank gives those of the slots it owns.
    pub(super) fn values_at<const D: usize>(
        &self,
        model: &Model<D>,
        slots: &[usize],
        k: usize,
        f: impl Fn(usize, &mut Vec<f64>),
    ) -> Vec<f64> {
        let own = self.own(model);
        let mut local = Vec::new();
        for &i in slots.iter().filter(|&&i| in_runs(&own, i)) {
            f(i, &mut local);
        }
        let Some(p) = self.part else {
            return local;
        };
        let mut counts = vec![0; p.dec.ranks];
        for &i in slots {
            counts[p.dec.owner(i)] += k;
        }
        let all = ops::gather_root(&local, &counts);
        if !p.is_root() {
            return Vec::new();
        }
        // A list in slot order arrives in its order where the ranks own slot ranges in
        // turn (slabs): no second copy.
        if !p.dec.is_pencils() && slots.windows(2).all(|w| w[0] < w[1]) {
            return all;
        }
        // Each rank's values in list order: walk the list, taking from each owner's run.
        let mut next: Vec<usize> = counts
            .iter()
            .scan(0, |at, &c| {
                let start = *at;
                *at += c;
                Some(start)
            })
            .collect();
        let mut out = Vec::with_capacity(k * slots.len());
        for &i in slots {
            let r = p.dec.owner(i);
            out.extend_from_slice(&all[next[r]..next[r] + k]);
            next[r] += k;
        }
        out
    }

    /// Writes `final.csv` (outputs::NodeFields), the ranks' rows in turn into one file in
    /// global node order, so that no rank holds the whole table. `Ok` on every rank
    /// only when every rank wrote its rows.
    pub(super) fn write_final<const D: usize>(
        &self,
        out: &std::path::Path,
        model: &Model<D>,
        s: &State<D>,
    ) -> Result<(), super::RunError> {
        use std::io::Write;
        let path = out.join("final.csv");
        let Some(p) = self.part else {
            let nodes = super::NodeFields::of(model, s);
            return crate::io::write_atomic_with(&path, |w| nodes.write_csv(w))
                .map_err(|e| super::RunError::Io(path.clone(), e));
        };
        if p.dec.is_pencils() {
            return self.write_final_merged(out, model, s, p);
        }
        let tmp = out.join(".final.csv.parts");
        let first: usize = self.nodes_per_rank[..p.rank].iter().sum();
        let mut result = Ok(());
        for r in 0..p.dec.ranks {
            if r == p.rank {
                let rows = super::outputs::FinalRows::new(model, s);
                let wrote = (|| -> std::io::Result<()> {
                    let file = match r {
                        0 => std::fs::File::create(&tmp)?,
                        _ => std::fs::OpenOptions::new().append(true).open(&tmp)?,
                    };
                    let mut w = std::io::BufWriter::new(file);
                    if r == 0 {
                        super::NodeFields::write_header(D, &mut w)?;
                    }
                    let mut id = first;
                    for run in p.owned_runs() {
                        id += rows.write(run.clone(), id, &mut w)?;
                    }
                    w.flush()?;
                    w.get_ref().sync_all()
                })();
                result = wrote.map_err(|e| super::RunError::Io(tmp.clone(), e));
            }
            // The next rank appends only once this one's rows are on disk.
            if !ops::agree(result.is_ok()) {
                return result.and(Err(super::RunError::Io(
                    path,
                    std::io::Error::other("another rank could not write its rows"),
                )));
            }
        }
        if p.is_root() {
            std::fs::rename(&tmp, &path).map_err(|e| super::RunError::Io(path.clone(), e))?;
        }
        Ok(())
    }

    /// [`Self::write_final`] in a pencil split, whose ranks' nodes interleave plane by
    /// plane: each rank writes its rows to a file of its own, and rank 0 then copies
    /// them run by run in slot order into `final.csv`, a line at a time.
    fn write_final_merged<const D: usize>(
        &self,
        out: &std::path::Path,
        model: &Model<D>,
        s: &State<D>,
        p: &Part,
    ) -> Result<(), super::RunError> {
        use std::io::{BufRead, Write};
        let path = out.join("final.csv");
        let piece = |r: usize| out.join(format!(".final.csv.r{r}"));
        let own = p.owned_runs();
        // The id of each own run's first node: the nodes before it in slot order.
        let mut firsts = Vec::with_capacity(own.len());
        let (mut before, mut at) = (0, 0);
        for run in own {
            before += nodes_in(model, at..run.start);
            firsts.push(before);
            at = run.start;
        }
        let mine = piece(p.rank);
        let wrote = (|| -> std::io::Result<()> {
            let rows = super::outputs::FinalRows::new(model, s);
            let mut w = std::io::BufWriter::new(std::fs::File::create(&mine)?);
            for (run, &first) in own.iter().zip(&firsts) {
                rows.write(run.clone(), first, &mut w)?;
            }
            w.flush()?;
            w.get_ref().sync_all()
        })();
        let result = wrote.map_err(|e| super::RunError::Io(mine.clone(), e));
        if !ops::agree(result.is_ok()) {
            return result.and(Err(super::RunError::Io(
                path,
                std::io::Error::other("another rank could not write its rows"),
            )));
        }
        let mut merged = Ok(());
        if p.is_root() {
            merged = (|| -> std::io::Result<()> {
                let mut runs: Vec<(Range<usize>, usize)> = (0..p.dec.ranks)
                    .flat_map(|r| p.dec.owned_runs(r).into_iter().map(move |o| (o, r)))
                    .collect();
                runs.sort_by_key(|(o, _)| o.start);
                let mut readers = (0..p.dec.ranks)
                    .map(|r| std::fs::File::open(piece(r)).map(std::io::BufReader::new))
                    .collect::<std::io::Result<Vec<_>>>()?;
                crate::io::write_atomic_with(&path, |w| {
                    super::NodeFields::write_header(D, w)?;
                    let mut line = String::new();
                    for (o, r) in &runs {
                        for _ in 0..nodes_in(model, o.clone()) {
                            line.clear();
                            if readers[*r].read_line(&mut line)? == 0 {
                                return Err(std::io::Error::other("a rank's rows end early"));
                            }
                            w.write_all(line.as_bytes())?;
                        }
                    }
                    Ok(())
                })?;
                for r in 0..p.dec.ranks {
                    std::fs::remove_file(piece(r))?;
                }
                Ok(())
            })()
            .map_err(|e| super::RunError::Io(path.clone(), e));
        }
        if !ops::agree(merged.is_ok()) {
            return merged.and(Err(super::RunError::Io(
                path,
                std::io::Error::other("rank 0 could not join the ranks' rows"),
            )));
        }
        Ok(())
    }

    /// The fields the pictures read (crate::io::pictures::plane_slots), on rank 0:
    /// per plane slot in slot order, its displacements and damage (`D + 1` values).
    pub(super) fn picture_fields<const D: usize>(
        &self,
        model: &Model<D>,
        s: &State<D>,
        damage: &[f64],
    ) -> PictureFields {
        let slots = crate::io::pictures::plane_slots(model);
        let values = self.values_at(model, &slots, D + 1, |i, out| {
            out.extend((0..D).map(|d| s.u[d][i]));
            out.push(damage[i]);
        });
        PictureFields { slots, values }
    }
}

/// What the end of a run measured over the ranks ([`Measure::end`]), from which rank 0
/// then writes alone.
pub(super) struct End {
    broken: u64,
    max_damage: f64,
    crack: Option<super::summary::CrackSummary>,
    pictures: Option<PictureFields>,
    /// On several ranks.
    split: bool,
}

impl<'a> Measure<'a> {
    /// The end of a run: the broken bonds (of `initial` intact at the start), the
    /// largest damage, a spread tracker's summary and the pictures' values, and on
    /// several ranks `final.csv` (written by the ranks in turn). Collective.
    pub(super) fn end<const D: usize>(
        &self,
        (model, s, initial): (&Model<D>, &State<D>, u64),
        (watch, history): (&super::crack_watch::CrackWatch, &crate::io::Table),
        out: &std::path::Path,
    ) -> Result<End, super::RunError> {
        let damage = model.damage();
        let end = End {
            broken: self.broken(model, initial),
            max_damage: self.max_damage(model, &damage),
            crack: match watch.is_spread() {
                true => watch.summary_spread(model, history, &damage),
                false => None,
            },
            pictures: self.part.map(|_| self.picture_fields(model, s, &damage)),
            split: self.part.is_some(),
        };
        if self.part.is_some() {
            self.write_final(out, model, s)?;
        }
        Ok(end)
    }
}

impl End {
    /// Whether the run was measured over several ranks, each holding its part.
    pub(super) fn is_split(&self) -> bool {
        self.split
    }

    /// On rank 0: `history.csv`, and `final.csv` where one process writes it; returns
    /// what final.csv holds on one process (empty on several ranks).
    pub(super) fn write_tables<const D: usize>(
        &self,
        opts: &super::RunOptions,
        (model, s): (&Model<D>, &State<D>),
        history: &crate::io::Table,
    ) -> Result<super::NodeFields, super::RunError> {
        if !self.split {
            return super::outputs::write_tables(opts, model, s, history);
        }
        super::write(&opts.out.join("history.csv"), history.to_csv().as_bytes())?;
        Ok(super::NodeFields::default())
    }

    /// On rank 0: the `crack.*` summary.
    pub(super) fn crack<const D: usize>(
        &mut self,
        watch: &super::crack_watch::CrackWatch,
        model: &Model<D>,
        history: &crate::io::Table,
    ) -> Option<super::summary::CrackSummary> {
        match watch.is_spread() {
            true => self.crack.take(),
            false => watch.summary(model, history),
        }
    }

    /// On rank 0: writes the pictures (outputs::pictures) and returns their names.
    pub(super) fn pictures<const D: usize>(
        &self,
        (opts, case): (&super::RunOptions, &crate::case::CaseSpec),
        (model, u): (&Model<D>, &[Vec<f64>; D]),
        observers: &[Observer],
        history: &crate::io::Table,
    ) -> Result<Vec<String>, super::RunError> {
        let at = self.pictures.as_ref().map(|f| move |i: usize| f.at::<D>(i));
        let at = at
            .as_ref()
            .map(|f| f as crate::io::pictures::FieldsAt<'_, D>);
        super::outputs::pictures(opts, case, (model, u, at), observers, history)
    }

    /// On rank 0: the displacement (m) and damage of plane slot `i`, as gathered for
    /// the pictures (crate::io::pictures::fields_at); several ranks only.
    pub(super) fn picture_at<const D: usize>(&self, i: usize) -> ([f64; D], f64) {
        self.pictures
            .as_ref()
            .expect("the pictures' values, gathered on several ranks")
            .at::<D>(i)
    }

    /// On rank 0: the measured counts into `summary`, in place of the model's own
    /// (a part's counts are not the model's).
    pub(super) fn count_into(&self, summary: &mut super::Summary, m: &Measure) {
        summary.broken_bonds = self.broken;
        summary.max_damage = self.max_damage;
        summary.model.elements = m.element_count;
    }
}

/// The values the pictures read, gathered on rank 0 ([`Measure::picture_fields`]).
pub(super) struct PictureFields {
    slots: Vec<usize>,
    values: Vec<f64>,
}

impl PictureFields {
    /// The displacement (m) and damage of plane slot `i` (crate::io::pictures::fields_at).
    pub(super) fn at<const D: usize>(&self, i: usize) -> ([f64; D], f64) {
        let k = self
            .slots
            .binary_search(&i)
            .expect("a slot of the plotted plane");
        let v = &self.values[k * (D + 1)..(k + 1) * (D + 1)];
        (std::array::from_fn(|d| v[d]), v[D])
    }
}

/// The slots this process measures, as ascending runs: its own on several ranks, all
/// on one.
fn own_runs<const D: usize>(model: &Model<D>, part: Option<&Part>) -> Vec<Range<usize>> {
    part.map_or_else(
        || std::iter::once(0..model.slots()).collect(),
        |p| p.owned_runs().to_vec(),
    )
}

fn nodes_in<const D: usize>(model: &Model<D>, slots: Range<usize>) -> usize {
    model.kind[slots]
        .iter()
        .filter(|k| **k != NodeKind::Absent)
        .count()
}
