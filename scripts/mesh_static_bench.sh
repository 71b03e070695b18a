#!/usr/bin/env bash
# A static solve of a 3D tetrahedral mesh of about 10^6 elements with the iterative
# solver (BiCGSTAB + ILU(0)): time, peak memory and iterations.
#
#   scripts/mesh_static_bench.sh [BIN] [SIZE_M] [METHOD]
#
# Meshes a 1 m cube with Gmsh (pip install gmsh) at element size SIZE_M (default 0.0165
# m: about 1.0e6 tetrahedra), then runs the uniaxial patch test on it (rollers on three
# faces, 200 MPa on the fourth) with solver.method = METHOD (default "krylov"; "direct" for the LU). Prints pdfem's summary
# figures, `pdfem check`'s estimate and /usr/bin/time's peak resident memory. docs/performance.md has the last run.
set -eu
bin=${1:-target/release/pdfem}
size=${2:-0.0165}
method=${3:-krylov}
work=$(mktemp -d)
python3 - "$work/cube.msh" "$size" <<'PY'
import sys, gmsh
out, h = sys.argv[1], float(sys.argv[2])
gmsh.initialize(); gmsh.option.setNumber("General.Terminal", 0)
gmsh.model.occ.addBox(-0.5, -0.5, -0.5, 1, 1, 1); gmsh.model.occ.synchronize()
gmsh.option.setNumber("Mesh.MeshSizeMin", h); gmsh.option.setNumber("Mesh.MeshSizeMax", h)
eps = 1e-6
def faces(axis, v):
    lo = [-1, -1, -1]; hi = [1, 1, 1]; lo[axis] = v - eps; hi[axis] = v + eps
    return [t for _, t in gmsh.model.getEntitiesInBoundingBox(*lo, *hi, 2)]
gmsh.model.addPhysicalGroup(3, [1], name="block")
for name, axis, v in [("x_min", 0, -0.5), ("x_max", 0, 0.5), ("y_min", 1, -0.5), ("z_min", 2, -0.5)]:
    gmsh.model.addPhysicalGroup(2, faces(axis, v), name=name)
gmsh.model.mesh.generate(3)
gmsh.option.setNumber("Mesh.MshFileVersion", 4.1); gmsh.option.setNumber("Mesh.Binary", 1)
gmsh.write(out); gmsh.finalize()
PY
sed -e "s#../../examples/meshes/block_coupled_tet.msh#$work/cube.msh#" \
    -e '/^\[pd\]/,/^horizon/d' -e 's/origin = \[-0.3, -0.3, -0.3\]/origin = [-0.5, -0.5, -0.5]/' \
    tests/data/block_coupled_tet.toml >"$work/cube.toml"
"$bin" check "$work/cube.toml" --set "solver.method=\"$method\"" --set solver.tolerance=1e-10 2>/dev/null >"$work/check.json"
python3 - "$work/check.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"check: estimate {s['estimated_run_s']:.1f} s, {s['memory_mib']:.0f} MiB ({s['estimate_basis']})")
PY
/usr/bin/time -v "$bin" run "$work/cube.toml" --out "$work/out" --set "solver.method=\"$method\"" \
    --set solver.tolerance=1e-10 2>"$work/time.txt" | tail -1
python3 - "$work/out/summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"elements {s['mesh']['elements']}, nodes {s['mesh']['nodes']}, unknowns {s['unknowns']}, "
      f"iterations {s.get('iterations', '–')}, solve {s['solve_wall_s']:.1f} s, run {s['wall_s']:.1f} s, "
      f"norm error {s['reference']['max_norm_error']:.1e}")
PY
grep -E "Maximum resident" "$work/time.txt"
rm -rf "$work"
