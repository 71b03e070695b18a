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
    for ranks in 2..=max_ranks {
        let mut fastest = [f64::INFINITY; 2];
        // What the history rows sum, per row or per slot, in rank order.
        let (mut energy_rows, mut broken_rows, mut intact) = (Vec::new(), Vec::new(), 0);
        for rank in 0..ranks {
            let (mut part, p) = Model::<D>::build_part(&spec, rank, ranks).unwrap();
            assert_eq!(
                part.kind, reference.kind,
                "every rank knows every node's kind"
            );
            let own = p.owned();
            let used = p.dec.used(rank);
            // The part's bond data equals the whole model's where the rank reads it.
            for i in used.clone() {
                for k in 0..reference.bonds.stencil.len() {
                    assert_eq!(
                        part.bonds.state.intact(i, k),
                        reference.bonds.state.intact(i, k),
                        "{ranks} ranks, rank {rank}: bond ({i}, {k})"
                    );
                }
                assert_eq!(
                    part.bonds.s_crit[i].to_bits(),
                    reference.bonds.s_crit[i].to_bits(),
                    "{ranks} ranks, rank {rank}: critical stretch at {i}"
                );
            }
            if let (Some(a), Some(b)) = (&part.bonds.bond_scale, &reference.bonds.bond_scale) {
                for k in 0..reference.bonds.stencil.len() {
                    for i in used.clone().filter(|&i| reference.bonds.state.intact(i, k)) {
                        assert_eq!(a[k * slots + i].to_bits(), b[k * slots + i].to_bits());
                    }
                }
            }
            // What a part cannot know alone: its own nodes' limit, reduced over the ranks.
            let ts = part.stable_time_step_in(own.clone());
            fastest = [fastest[0].min(ts.pd), fastest[1].min(ts.fem)];
            // Its forces and breaks at its own nodes are the whole model's, bit for bit.
            let mut f: [Vec<f64>; D] = std::array::from_fn(|_| vec![0.0; slots]);
            let initial = part.bonds.state.copy_of(own.clone());
            part.internal_force(&u, &mut f);
            let rows = own.start / row_len..own.end.div_ceil(row_len);
            energy_rows.extend(part.bonds.energy_rows(&u, rows.clone()));
            broken_rows.extend(part.bonds.broken_energy_rows(&initial, rows));
            intact += part.bonds.state.count_intact_in(own.clone());
            for i in own.clone().filter(|&i| part.kind[i] != NodeKind::Absent) {
                for d in 0..D {
                    assert_eq!(
                        f[d][i].to_bits(),
                        f_whole[d][i].to_bits(),
                        "{ranks} ranks, rank {rank}: force {d} at slot {i}"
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
            let held = part.bonds.held.clone();
            assert!(held.len() < slots || ranks == 1);
            assert!(held.start <= used.start && held.end >= used.end);
        }
        assert_eq!(fastest, [whole_ts.pd, whole_ts.fem], "{ranks} ranks");
        // The parts' row totals, added in row order, are the whole model's sums to the
        // bit; their own slots' bonds count the whole model's.
        let sum = |v: &[f64]| v.iter().sum::<f64>().to_bits();
        assert_eq!(sum(&energy_rows), whole.bonds.energy(&u).to_bits());
        let broken = whole.bonds.broken_energy(&reference.bonds.state);
        assert!(broken > 0.0);
        assert_eq!(sum(&broken_rows), broken.to_bits());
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
