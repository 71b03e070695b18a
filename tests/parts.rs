//! A rank's part of the model (Model::build_part): what a distributed run builds on
//! each rank instead of the whole model. Checked here without MPI: a part, given the
//! whole displacement field, must compute the same forces and break the same bonds at
//! its own nodes as the whole model, to the bit, since a distributed run relies on
//! exactly that (tests/distributed.rs checks the runs themselves under mpirun).

use pdfem::case::build::model_spec;
use pdfem::case::{apply_overrides, CaseSpec};
use pdfem::coupling::{Model, NodeKind};

fn case(path: &str, sets: &[&str]) -> CaseSpec {
    let text = std::fs::read_to_string(path).unwrap();
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    apply_overrides(&text, path, &sets).unwrap()
}

/// A displacement field with stretches of a few critical stretches, so that bonds
/// break: a fixed hash of (slot, axis), ±`amp` (m).
fn rough_field<const D: usize>(slots: usize, amp: f64) -> [Vec<f64>; D] {
    std::array::from_fn(|d| {
        (0..slots)
            .map(|i| {
                let h = (i as u64 * 2654435761 + d as u64 * 40503).wrapping_mul(0x9E3779B97F4A7C15);
                amp * ((h >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
            })
            .collect()
    })
}

fn parts_match_the_whole<const D: usize>(case: &CaseSpec, max_ranks: usize) {
    let splits: Vec<(usize, usize)> = (2..=max_ranks).map(|r| (r, 1)).collect();
    splits_match_the_whole::<D>(case, &splits);
}

/// Every `(ranks, pieces)` split (pieces per plane of a pencil split; 1: slabs).
fn splits_match_the_whole<const D: usize>(case: &CaseSpec, splits: &[(usize, usize)]) {
    let spec = model_spec(case).unwrap();
    let mut whole = Model::<D>::build(&spec).unwrap();
    let slots = whole.slots();
    let u = rough_field::<D>(slots, 0.1 * whole.grid.spacing);
    let whole_ts = whole.stable_time_step();
    let mut f_whole: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
    let reference = whole.clone();
    let broke = whole.internal_force(&u, &mut f_whole);
    assert!(broke > 0, "the field breaks bonds");
    let row_len = whole.grid.row_len();
    for &(ranks, pieces) in splits {
        let mut fastest = [f64::INFINITY; 2];
        // What the history rows sum, per row (with its index) or per slot.
        let (mut energy_rows, mut broken_rows, mut intact) = (Vec::new(), Vec::new(), 0);
        let mut held_slots = 0;
        for rank in 0..ranks {
            let (mut part, p) = match pieces {
                1 => Model::<D>::build_part(&spec, rank, ranks).unwrap(),
                n => Model::<D>::build_pencil_part(&spec, rank, ranks, n).unwrap(),
            };
            assert_eq!(
                part.kind, reference.kind,
                "every rank knows every node's kind"
            );
            let own = p.owned_runs().to_vec();
            let own_slots = || own.iter().flat_map(|r| r.clone());
            let used = p.dec.used_runs(rank);
            let split = format!("{ranks} ranks ({pieces} per plane), rank {rank}");
            // The part's bond data equals the whole model's where the rank reads it:
            // the bonds whose two ends it reads (a bond from the halo's edge to beyond
            // it adds to no force the rank owns, and a pencil does not build it).
            let mut reads = vec![false; slots];
            for i in used.iter().flat_map(|r| r.clone()) {
                reads[i] = true;
            }
            let offsets = &reference.bonds.stencil.offsets;
            for i in used.iter().flat_map(|r| r.clone()) {
                for (k, o) in offsets.iter().enumerate() {
                    let j = i as isize + o.delta;
                    if !usize::try_from(j).is_ok_and(|j| j < slots && reads[j]) {
                        continue;
                    }
                    assert_eq!(
                        part.bonds.state.intact(i, k),
                        reference.bonds.state.intact(i, k),
                        "{split}: bond ({i}, {k})"
                    );
                }
                assert_eq!(
                    part.bonds.s_crit[i].to_bits(),
                    reference.bonds.s_crit[i].to_bits(),
                    "{split}: critical stretch at {i}"
                );
            }
            if let (Some(a), Some(b)) = (&part.bonds.bond_scale, &reference.bonds.bond_scale) {
                for k in 0..reference.bonds.stencil.len() {
                    for i in used
                        .iter()
                        .flat_map(|r| r.clone())
                        .filter(|&i| reference.bonds.state.intact(i, k))
                    {
                        assert_eq!(a[k * slots + i].to_bits(), b[k * slots + i].to_bits());
                    }
                }
            }
            // What a part cannot know alone: its own nodes' limit, reduced over the ranks.
            for r in &own {
                let ts = part.stable_time_step_in(r.clone());
                fastest = [fastest[0].min(ts.pd), fastest[1].min(ts.fem)];
            }
            // Its forces and breaks at its own nodes are the whole model's, bit for bit.
            let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
            let initial: Vec<_> = own
                .iter()
                .map(|r| part.bonds.state.copy_of(std::slice::from_ref(r)))
                .collect();
            part.internal_force(&u, &mut f);
            for (r, initial) in own.iter().zip(&initial) {
                let rows = r.start / row_len..r.end.div_ceil(row_len);
                let e = part.bonds.energy_rows(&u, rows.clone());
                let b = part.bonds.broken_energy_rows(initial, rows.clone());
                energy_rows.extend(rows.clone().zip(e));
                broken_rows.extend(rows.zip(b));
                intact += part.bonds.state.count_intact_in(r.clone());
            }
            for i in own_slots().filter(|&i| part.kind[i] != NodeKind::Absent) {
                for d in 0..D {
                    assert_eq!(
                        f[d][i].to_bits(),
                        f_whole[d][i].to_bits(),
                        "{split}: force {d} at slot {i}"
                    );
                }
                for k in 0..reference.bonds.stencil.len() {
                    assert_eq!(
                        part.bonds.state.intact(i, k),
                        whole.bonds.state.intact(i, k)
                    );
                }
            }
            // It holds little of the rest: the bonds of at most its part and margins.
            let held = &part.bonds.held_runs;
            held_slots += held.iter().map(|r| r.len()).sum::<usize>();
            assert!(held.iter().map(|r| r.len()).sum::<usize>() < slots || ranks == 1);
            for r in &used {
                assert!(held.iter().any(|h| h.start <= r.start && h.end >= r.end));
            }
        }
        assert_eq!(fastest, [whole_ts.pd, whole_ts.fem], "{ranks} ranks");
        // The parts together hold about the lattice once: their halos are thin.
        assert!(
            held_slots < 2 * slots,
            "{ranks} ranks hold {held_slots} of {slots} slots"
        );
        // The parts' row totals, added exactly, are the whole model's sums to the bit
        // (each row once, from its owner); their own slots' bonds count the whole
        // model's.
        let sum = |v: &mut Vec<(usize, f64)>| {
            v.sort_by_key(|x| x.0);
            assert!(v.windows(2).all(|w| w[0].0 < w[1].0), "a row summed twice");
            pdfem::numeric::ExactSum::sum(v.iter().map(|x| x.1)).to_bits()
        };
        assert_eq!(sum(&mut energy_rows), whole.bonds.energy(&u).to_bits());
        let broken = whole.bonds.broken_energy(&reference.bonds.state);
        assert!(broken > 0.0);
        assert_eq!(sum(&mut broken_rows), broken.to_bits());
        assert_eq!(intact, whole.bonds.state.count_intact());
    }
}

#[test]
fn a_pure_pd_part_with_surface_factors_and_a_pre_crack_sweeps_the_whole_models_bits() {
    let c = case(
        "examples/quickstart.toml",
        &["model.surface_correction=true"],
    );
    parts_match_the_whole::<2>(&c, 3);
}

#[test]
fn a_coupled_part_sweeps_the_whole_models_bits() {
    parts_match_the_whole::<2>(&case("examples/dlsp_coupled.toml", &[]), 2);
}

#[test]
fn a_3d_coupled_part_sweeps_the_whole_models_bits() {
    parts_match_the_whole::<3>(&case("examples/notched_bar_3d.toml", &[]), 4);
}

/// A pencil split (pieces of every plane's rows as well as blocks of slabs): the block
/// tension case as pure PD, whose rows of 27 slots put up to ten rows in one of the
/// sweep's groups, so that groups run across pencils and across planes.
#[test]
fn a_3d_pencil_part_sweeps_the_whole_models_bits() {
    let c = case(
        "examples/block_tension_3d.toml",
        &["fem.layer=0", "material.critical_stretch=0.02"],
    );
    splits_match_the_whole::<3>(&c, &[(2, 2), (3, 3), (4, 2), (6, 3)]);
    // Rows longer than the sweep's block (267 slots): a group is one row, and a ghost
    // row is swept for the offsets that reach the pencil's own rows only.
    let c = case(
        "examples/block_tension_3d.toml",
        &[
            "fem.layer=0",
            "material.critical_stretch=0.02",
            "geometry.body={type=\"box\", min=[0.0, 0.0, 0.0], max=[0.26, 0.012, 0.03]}",
        ],
    );
    splits_match_the_whole::<3>(&c, &[(2, 2), (4, 2)]);
    // With the surface correction (two reaches of margin along both cut axes).
    let c = case(
        "examples/block_tension_3d.toml",
        &[
            "fem.layer=0",
            "material.critical_stretch=0.02",
            "model.surface_correction=true",
        ],
    );
    splits_match_the_whole::<3>(&c, &[(2, 2), (4, 2)]);
}

/// The coupled 3D bar in pencils: FEM grips whose elements cross the pencils' row
/// cuts, a pre-crack, and the PD corners of elements, whose critical stretch reads the
/// elements one row on.
#[test]
fn a_3d_coupled_pencil_part_sweeps_the_whole_models_bits() {
    let c = case("examples/notched_bar_3d.toml", &[]);
    splits_match_the_whole::<3>(&c, &[(2, 2), (3, 3), (4, 2)]);
}

#[test]
fn a_pencil_split_refuses_pieces_that_do_not_divide_the_ranks() {
    let err = |path: &str, sets: &[&str], ranks: usize, pieces: usize| {
        let spec = model_spec(&case(path, sets)).unwrap();
        let Err(e) = Model::<3>::build_pencil_part(&spec, 0, ranks, pieces) else {
            panic!("{path} {sets:?} split in pencils");
        };
        e.to_string()
    };
    let block = "examples/block_tension_3d.toml";
    assert!(err(block, &["fem.layer=0"], 4, 3).contains("do not divide 4 ranks"));
}

#[test]
fn more_ranks_than_slabs_is_refused_by_the_part_build() {
    let spec = model_spec(&case("examples/dlsp_coupled.toml", &[])).unwrap();
    let Err(err) = Model::<2>::build_part(&spec, 1, 3) else {
        panic!("3 ranks on 2 slabs were accepted");
    };
    let text = err.to_string();
    assert!(
        text.contains("mpirun -np") && text.contains("use at most 2 ranks"),
        "{text}"
    );
}

/// What a rank of an explicit run sums of the supports and loads: it keeps the entries
/// of its own nodes only (Loading::kept), and the ranks' exact sums are joined. The
/// external power and the grips' kinetic energy must then be the whole model's bits
/// for any split, with every entry kept by exactly one rank.
#[test]
fn the_supports_and_loads_summed_over_each_parts_own_entries_are_the_whole_models_bits() {
    use pdfem::numeric::ExactSum;
    use pdfem::observe::{external_power, external_power_sum, prescribed_kinetic_energy};
    use pdfem::observe::{prescribed_speed_sum, speed_sums};
    use pdfem::solver::{Explicit, State};
    let c = case(
        "examples/notched_bar_3d.toml",
        &["load=[{set=\"top\", force=[1.5, -0.5, 2.0]}, {set=\"bottom\", body_force=[3.0e3, 0.0, 0.0]}]"],
    );
    let su = pdfem::case::build::setup::<3>(&c).unwrap();
    let model = &su.model;
    let slots = model.slots();
    let mut s = State::<3>::at_rest(slots);
    s.v = rough_field::<3>(slots, 2.0);
    s.f_int = rough_field::<3>(slots, 1.0e3);
    // Halfway up the grips' ramp, so that their velocity is not zero.
    s.time = 1.0e-5;
    let whole = Explicit::new(model, 1e-8, su.loading.clone());
    let power = external_power(&whole, model, &s);
    let kinetic = prescribed_kinetic_energy(&whole, model, &s);
    let entries = |l: &pdfem::bc::Loading<3>| {
        let c: usize = l.constraints.iter().map(|c| c.slots.len()).sum();
        c + l.loads.iter().map(|l| l.forces.len()).sum::<usize>()
    };
    assert!(power != 0.0 && kinetic > 0.0);
    let spec = model_spec(&c).unwrap();
    for (ranks, pieces) in [(2, 1), (3, 1), (4, 2)] {
        let (mut p_sum, mut k_sum, mut speeds) =
            (ExactSum::new(), ExactSum::new(), ExactSum::new());
        let mut kept = 0;
        for rank in 0..ranks {
            let (_, p) = match pieces {
                1 => Model::<3>::build_part(&spec, rank, ranks).unwrap(),
                n => Model::<3>::build_pencil_part(&spec, rank, ranks, n).unwrap(),
            };
            let own = p.owned_runs().to_vec();
            let mine = su
                .loading
                .clone()
                .kept(|i| own.iter().any(|r| r.contains(&i)));
            kept += entries(&mine);
            let solver = Explicit::new(model, 1e-8, mine);
            p_sum.merge(&external_power_sum(&solver, &s));
            k_sum.merge(&prescribed_speed_sum(&solver, model, &s));
            speeds.merge(&speed_sums(model, &s, Some(&p)));
        }
        assert_eq!(
            kept,
            entries(&su.loading),
            "{ranks} ranks: each entry kept once"
        );
        assert_eq!(p_sum.value().to_bits(), power.to_bits(), "{ranks} ranks");
        let k = 0.5 * model.node_mass() * k_sum.value();
        assert_eq!(k.to_bits(), kinetic.to_bits(), "{ranks} ranks");
        assert_eq!(
            speeds.value().to_bits(),
            speed_sums(model, &s, None).value().to_bits()
        );
    }
}
