#!/usr/bin/env bash
# Peer benchmark: LAMMPS's state-based LPS (pair peri/lps, 3D, nu = 0.3) on the lattice of
# `pdfem bench --formulation lps`. The options are lammps_pmb.sh's; prints
#   lammps_lps points=N bonds_per_point=B steps=S wall_s=T bond_evals_per_s=X
exec "$(dirname "${BASH_SOURCE[0]}")/lammps_pmb.sh" "$@" --pair lps
