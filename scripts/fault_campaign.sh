#!/usr/bin/env bash
# Fault campaign: bad inputs and injected faults against the pdfem binary.
#
#   scripts/fault_campaign.sh [BIN] [WORKDIR]
#
# Every input below is wrong on purpose (a bad value, a key of another solver, a run
# that cannot fit, a damaged checkpoint, a signal in the middle of a run), so the only
# acceptable outcomes are a clear refusal (exit 2), a stopped run (3), a relaxation that
# did not converge (4) or an interruption (128 + the signal: 129 HUP, 130 INT, 131 QUIT,
# 138 USR1, 143 TERM). Counted as failures: a panic (101) or
# abort (134, 139), a hang (no answer within the time limit, exit 124), and a silent
# wrong result (exit 0). Prints one line per input and a closing tally; exits non-zero
# if any failure was seen. docs/reliability.md has the last campaign's figures.
set -u
bin=${1:-target/release/pdfem}
work=${2:-$(mktemp -d)}
limit=${LIMIT:-60}
mkdir -p "$work"
total=0 panics=0 hangs=0 silent=0 refused=0
declare -A codes=()

classify() { # name, exit code
    total=$((total + 1))
    codes[$2]=$((${codes[$2]:-0} + 1))
    case $2 in
        2 | 3 | 4 | 129 | 130 | 131 | 138 | 143) refused=$((refused + 1)); verdict=ok ;;
        0) silent=$((silent + 1)); verdict="SILENT (exit 0 on a bad input)" ;;
        124) hangs=$((hangs + 1)); verdict="HANG (no answer in ${limit} s)" ;;
        *) panics=$((panics + 1)); verdict="PANIC/ABORT (exit $2)" ;;
    esac
    printf '%-70s exit %-4s %s\n' "$1" "$2" "$verdict"
}

run_case() { # name, args...
    local name=$1
    shift
    timeout -s KILL "$limit" "$bin" "$@" >"$work/out.txt" 2>"$work/err.txt" </dev/null
    local rc=$?
    [ $rc -eq 137 ] && rc=124
    classify "$name" $rc
}

# 1. Mutated keys, each wrong for every example.
mutations=(
    'material.youngs_modulus=-1'
    'material.youngs_modulus=0'
    'material.youngs_modulus=nan'
    'material.density=0'
    'material.density=inf'
    'material.poisson_ratio=1.5'
    'lattice.spacing=0'
    'lattice.spacing=-1e-3'
    'lattice.spacing=1e-9'
    'lattice.horizon=0.5'
    'lattice.horizon=1e300'
    'model.setting="4d"'
    'model.kernel="quadratic"'
    'fem.layer=-1'
    'output.vtu_every=-1'
    'solver.type="implicit-magic"'
    'solver.bogus=1'
    'solver.safety=2'
    'solver.damping=-1'
    'solver.tolerance=-1'
    'solver.end_time=-1'
    'solver.load_steps=0'
    'solver.max_iterations=0'
    'solver.method="lu"'
    'solver.dt=1.0'
    'bc.0.value=nan'
    'material.energy_release_rate=-1'
    'fem.faces=["w+"]'
    'geometry.body.type="blob"'
    'solver.residual_tolerance=0'
    'solver.stopping="sideways"'
    'solver.damping_estimate="guess"'
)
for ex in examples/*.toml; do
    stem=$(basename "$ex" .toml)
    for m in "${mutations[@]}"; do
        run_case "$stem --set $m" check "$ex" --set "$m"
    done
done

# 1b. Inputs wrong only for one formulation: a Poisson ratio bond-based PD cannot
# represent, and the state-based model's own limits.
run_case "bond-based with nu = 0.3" check examples/quickstart.toml --set material.poisson_ratio=0.3
for m in 'material.poisson_ratio=0.5 --set model.setting="plane-strain"' \
    'material.poisson_ratio=-1' 'material.poisson_ratio=1' \
    'model.setting="1d" --set model.area=1e-4' 'model.formulation="psi"' \
    'material.energy_release_rate=100 --set material.s0_calibration="lattice"'; do
    eval run_case "'plate_tension_lps --set $m'" check examples/plate_tension_lps.toml --set $m
done
run_case "lps with solver.cascade_patch" run scripts/lefm/cct.toml --quiet --out "$work/lps-patch" \
    --set 'model.formulation="lps"' --set material.poisson_ratio=0.3 --set solver.cascade_patch=3.5

# 1c. Adaptive coupling and graded FEM: a threshold at which bonds would break before
# their node turns PD, a margin under one horizon, levels out of range, solvers that
# cannot switch, and the Krylov solver (uniform-lattice multigrid) on graded FEM.
for m in 'adaptive.kappa=1.5' 'adaptive.kappa=0' 'adaptive.margin=0.2' 'adaptive.every=0' \
    'fem.coarsen_levels=20' 'solver={type="static"}'; do
    run_case "large_plate_adaptive --set $m" check examples/large_plate_adaptive.toml --set "$m"
done
run_case "hole_plate_adaptive implicit" check examples/hole_plate_adaptive.toml \
    --set 'solver={type="quasi-static", mode="implicit", load_steps=10}'
for m in 'solver.method="krylov"' \
    'solver={type="quasi-static", mode="implicit", load_steps=10, method="krylov"}'; do
    run_case "large_plate_static --set $m" check examples/large_plate_static.toml --set "$m"
done

# A copy of file $1 with its byte at offset $2 set to 0x7f, as $3.
flip() {
    cp "$1" "$3"
    printf '\x7f' | dd of="$3" bs=1 seek="$2" conv=notrunc status=none
}

# An input that may be damaged or may still be valid: a refusal or a finished run are
# both fine, a panic or a hang are not.
either_case() { # name, args...
    local name=$1
    shift
    timeout -s KILL "$limit" "$bin" "$@" >/dev/null 2>&1 </dev/null
    local rc=$?
    [ $rc -eq 137 ] && rc=124
    [ $rc -eq 0 ] && rc=2
    classify "$name" $rc
}

# 1d. Damaged mesh files: truncations and flipped bytes of real Gmsh files (text and
# binary, 2D and 3D), a second-order mesh, a mesh of the wrong dimension, and paths that
# are no mesh file. Each must be refused with the section and line or byte.
mesh_case() { # name, mesh path, case
    run_case "$1" check "$3" --set "geometry.mesh=\"$2\""
}
for src in plate_tri.msh plate_tri_binary.msh block_tet.msh block_tet_binary.msh; do
    case $src in block*) ex=tests/data/block_coupled_tet.toml ;; *) ex=examples/plate_tension_mesh.toml ;; esac
    size=$(stat -c %s "examples/meshes/$src")
    for frac in 0 1 7 23 50 77 93 99; do
        cut=$((size * frac / 100))
        head -c "$cut" "examples/meshes/$src" >"$work/cut-$frac-$src"
        mesh_case "$src truncated to $frac %" "$work/cut-$frac-$src" "$ex"
    done
    for at in 40 300 1000 5000 12000; do
        flip "examples/meshes/$src" $at "$work/flip-$at-$src"
        # A flipped byte inside a coordinate can leave a valid mesh (a moved node).
        either_case "$src with byte $at flipped" check "$ex" --set "geometry.mesh=\"$work/flip-$at-$src\""
    done
done
mesh_case "second-order triangles" "$PWD/tests/data/plate_tri6.msh" examples/plate_tension_mesh.toml
mesh_case "a 3D mesh in a plane case" "$PWD/examples/meshes/block_tet.msh" examples/plate_tension_mesh.toml
mesh_case "a 2D mesh in a 3D case" "$PWD/examples/meshes/plate_tri.msh" tests/data/block_coupled_tet.toml
mesh_case "a missing mesh file" "$work/none.msh" examples/plate_tension_mesh.toml
mesh_case "a folder as the mesh" "$work" examples/plate_tension_mesh.toml
mesh_case "/dev/zero as the mesh" /dev/zero examples/plate_tension_mesh.toml
mesh_case "a case file as the mesh" "$PWD/examples/plate_tension.toml" examples/plate_tension_mesh.toml
run_case "mesh and body both" check examples/plate_tension_mesh.toml --set 'geometry.body={type="box", min=[0,0], max=[1,1]}'
run_case "a physical group unknown" check examples/plate_tension_mesh.toml --set 'sets.left={physical="nowhere"}'
run_case "a physical set on a lattice" check examples/plate_tension.toml --set 'sets.left={physical="left"}'
run_case "[pd] on a lattice" check examples/plate_tension.toml --set 'pd.horizon=0.03' --set 'pd.regions=[{physical="core"}]'
run_case "pd.horizon below the spacing" check examples/plate_tension_mesh_coupled.toml --set pd.horizon=0.001
run_case "pd.horizon negative" check examples/plate_tension_mesh_coupled.toml --set pd.horizon=-1
run_case "pd with nu = 0.3" check examples/plate_tension_mesh_coupled.toml --set material.poisson_ratio=0.3
run_case "a mesh body free to move" run examples/plate_tension_mesh.toml --set 'bc=[]' --out "$work/free-mesh"

# 1e. STL bodies: truncations and flipped bytes of a binary (Gmsh's) and a text STL,
# and STL shapes where none can be. The base case is examples/block_tension_3d.toml,
# whose box tests/data/block.stl is.
stl_case() { # name, stl path, extra args...
    local name=$1 file=$2
    shift 2
    run_case "$name" check examples/block_tension_3d.toml --set "geometry.body={type=\"stl\", file=\"$file\"}" "$@"
}
for src in examples/meshes/ball.stl tests/data/block.stl; do
    size=$(stat -c %s "$src")
    base=$(basename "$src")
    for frac in 0 1 7 23 50 77 93 99; do
        head -c $((size * frac / 100)) "$src" >"$work/cut-$frac-$base"
        stl_case "$base truncated to $frac %" "$work/cut-$frac-$base"
    done
    for at in 40 83 300 1000 100000; do
        [ "$at" -lt "$size" ] || continue
        flip "$src" $at "$work/flip-$at-$base"
        # A flipped byte in a header or a coordinate's last digit can leave a valid
        # surface.
        either_case "$base with byte $at flipped" check examples/block_tension_3d.toml \
            --set "geometry.body={type=\"stl\", file=\"$work/flip-$at-$base\"}"
    done
done
awk 'NR <= 2 || NR > 9' tests/data/block.stl >"$work/open.stl"
stl_case "an open STL (a facet missing)" "$work/open.stl"
sed '3,9{s/vertex 0.0 0.0 0.0/vertex 0.0 0.0 0.001/}' tests/data/block.stl >"$work/moved.stl"
stl_case "an STL with a vertex moved off its neighbours" "$work/moved.stl"
stl_case "a missing STL" "$work/none.stl"
stl_case "a folder as the STL" "$work"
stl_case "/dev/zero as the STL" /dev/zero
stl_case "a mesh file as the STL" "$PWD/examples/meshes/block_tet.msh"
stl_case "a case file as the STL" "$PWD/examples/plate_tension.toml"
run_case "an STL body in a 2D case" check examples/plate_tension.toml --set "geometry.body={type=\"stl\", file=\"$PWD/tests/data/block.stl\"}"
run_case "an STL as a node set" check examples/block_tension_3d.toml --set "sets.top={type=\"stl\", file=\"$PWD/tests/data/block.stl\"}"
run_case "an STL as an FEM region" check examples/block_tension_3d.toml --set "fem.regions=[{type=\"stl\", file=\"$PWD/tests/data/block.stl\"}]"

# 2. Damaged checkpoints: flipped bits and truncations of a real one.
ck="$work/ck"
rm -rf "$ck"
"$bin" run examples/quickstart.toml --out "$ck" --quiet --checkpoint-every 50 \
    --set lattice.spacing=1e-3 --set solver.end_time=1e-4 >/dev/null 2>&1
if [ -f "$ck/checkpoint.bin" ]; then
    cp "$ck/checkpoint.bin" "$work/good.bin"
    size=$(stat -c %s "$work/good.bin")
    for k in $(seq 1 20); do
        cp "$work/good.bin" "$ck/checkpoint.bin"
        off=$(((k * 7919) % size))
        byte=$(od -An -tu1 -j "$off" -N1 "$ck/checkpoint.bin" | tr -d ' ')
        printf "$(printf '\\%03o' $((byte ^ (1 << (k % 8)))))" |
            dd of="$ck/checkpoint.bin" bs=1 seek="$off" conv=notrunc status=none
        run_case "checkpoint bit $((k % 8)) flipped at byte $off" resume "$ck" --quiet
    done
    for frac in 0 1 2 3 5 7 9; do
        head -c $((size * frac / 10)) "$work/good.bin" >"$ck/checkpoint.bin"
        run_case "checkpoint truncated to ${frac}0 %" resume "$ck" --quiet
    done
    echo 'garbage' >"$ck/checkpoint.bin"
    run_case "checkpoint replaced by text" resume "$ck" --quiet
    ln -sf /dev/zero "$ck/checkpoint.bin"
    run_case "checkpoint a link to /dev/zero" resume "$ck" --quiet
    rm -f "$ck/checkpoint.bin" && truncate -s 1T "$ck/checkpoint.bin"
    run_case "checkpoint of 1 TiB (sparse)" resume "$ck" --quiet
    rm -f "$ck/checkpoint.bin"
    cp "$work/good.bin" "$ck/checkpoint.bin"
fi

# 3. Misuse of the command line.
run_case "--threads 0" run examples/quickstart.toml --threads 0 --out "$work/t0"
run_case "--threads 100000" run examples/quickstart.toml --threads 100000 --out "$work/t100k"
for v in nan inf -inf; do
    run_case "fem.layer = $v" run examples/quickstart.toml --set fem.layer=$v --out "$work/layer-$v"
    run_case "material.density = $v" check examples/quickstart.toml --set material.density=$v
done
run_case "solver.end_time = 1e20" check examples/quickstart.toml --set solver.end_time=1e20
run_case "solver.end_time = 1e300" check examples/quickstart.toml --set solver.end_time=1e300
for a in "--points 0" "--points 10" "--steps 0" "--stretch nan" "--stretch -1" "--fem-layer nan" \
    "--mode krylov --side 0" "--mode adr --tol 0" "--mode adr --tol nan"; do
    # shellcheck disable=SC2086
    run_case "bench $a" bench $a
done
run_case "--out over an earlier run" run examples/quickstart.toml --out "$ck" --quiet
run_case "missing case file" check "$work/no-such-case.toml"
run_case "--set without =" check examples/quickstart.toml --set lattice.spacing
run_case "--set of an unknown key" check examples/quickstart.toml --set lattice.spacingg=1
run_case "--checkpoint-every 0" run examples/quickstart.toml --checkpoint-every 0 --out "$work/c0"
run_case "resume without a checkpoint" resume "$work/nothing-here"
run_case "/dev/zero as the case file" check /dev/zero
rm -f "$work/fifo.toml" && mkfifo "$work/fifo.toml"
run_case "a FIFO as the case file" check "$work/fifo.toml"
head -c 20000000 /dev/zero | tr '\0' '#' >"$work/huge.toml"
run_case "a 20 MB case file" check "$work/huge.toml"
printf 'name = "\377"\n' >"$work/latin1.toml"
run_case "a case file that is not UTF-8" check "$work/latin1.toml"
run_case "check --json of a bad case" check --json examples/quickstart.toml --set lattice.spacing=-1
run_case "reference.traction = 0" run examples/plate_tension.toml --set reference.traction=0 --out "$work/ref0"
run_case "an empty name" check examples/plate_tension.toml --set 'name=" "'
run_case "fem.regions outside the body" check examples/plate_tension.toml --set 'fem.regions=[{type="box", min=[5,5], max=[6,6]}]'
run_case "no_fail outside the body" check examples/quickstart.toml --set 'no_fail=[{type="box", min=[1,1], max=[2,2]}]'
run_case "adaptive.initial_pd outside the body" check examples/hole_plate_adaptive.toml --set 'adaptive.initial_pd=[{type="ball", center=[5,5], radius=0.1}]'

# 4. Signals in the middle of runs: each must stop with 128 + its number (a checkpoint
# written), never hang or exit 0.
for sig in INT TERM HUP QUIT USR1; do
    for ex in examples/quickstart.toml examples/hole_plate_stepped.toml; do
        d="$work/sig-$sig-$(basename "$ex" .toml)"
        rm -rf "$d"
        # The quickstart ends in about 1 s now, as early as the signal: five times as
        # long, so that the signal always lands mid-run.
        extra=()
        [ "$ex" = examples/quickstart.toml ] && extra=(--set solver.end_time=3e-3)
        timeout -s KILL "$limit" "$bin" run "$ex" --out "$d" --quiet "${extra[@]}" </dev/null >/dev/null 2>&1 &
        pid=$!
        sleep 1
        # To pdfem itself, the child of `timeout`: timeout forwards only some signals
        # (not SIGUSR1, which would kill timeout and leave pdfem running).
        pkill -"$sig" -P $pid 2>/dev/null
        wait $pid
        rc=$?
        [ $rc -eq 137 ] && rc=124
        # A clean stop leaves a checkpoint; a process the signal killed does not (and
        # exits with the same 128 + n), so that counts as an abort.
        [ $rc -gt 128 ] && [ $rc -ne 124 ] && [ ! -f "$d/checkpoint.bin" ] && rc=99
        classify "SIG$sig during $(basename "$ex")" $rc
    done
done

echo
echo "inputs: $total  refused or stopped cleanly: $refused  panics: $panics  hangs: $hangs  silent wrong results: $silent"
for c in "${!codes[@]}"; do echo "  exit $c: ${codes[$c]}"; done | sort
[ $((panics + hangs + silent)) -eq 0 ]
