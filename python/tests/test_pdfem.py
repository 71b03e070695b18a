"""The Python module against the command: same case, same bits."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import pdfem

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
PDFEM = Path(os.environ.get("PDFEM_BIN", REPO / "target" / "release" / "pdfem"))


def cli(*args: str) -> subprocess.CompletedProcess:
    if not PDFEM.exists():
        if "PDFEM_BIN" in os.environ:  # CI names it: a missing binary is a failure there
            pytest.fail(f"PDFEM_BIN={PDFEM} does not exist")
        pytest.skip(f"{PDFEM} is not built (cargo build --release, or set PDFEM_BIN)")
    return subprocess.run([str(PDFEM), *args], capture_output=True, text=True, check=False)


def read_final(path: Path) -> dict:
    """final.csv as arrays: the text read back with float(), which round-trips the
    shortest representation pdfem writes, so equal bits compare equal."""
    lines = path.read_text().splitlines()
    head = lines[0].split(",")
    rows = [l.split(",") for l in lines[1:]]
    cols = {h: [r[k] for r in rows] for k, h in enumerate(head)}
    axes = [a for a in "xyz" if f"{a}_m" in cols]
    f = lambda c: np.array([float(v) for v in cols[c]])
    return {
        "id": np.array([int(v) for v in cols["id"]]),
        "position": np.stack([f(f"{a}_m") for a in axes], axis=1),
        "kind": np.array(
            [pdfem.KIND_FEM if v == "fem" else pdfem.KIND_PD for v in cols["kind"]],
            dtype=np.uint8,
        ),
        "displacement": np.stack([f(f"u{a}_m") for a in axes], axis=1),
        "max_stretch": f("max_stretch"),
        "damage": f("damage"),
    }


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def cli_quickstart(tmp_path_factory) -> Path:
    """The quickstart (explicit dynamics with fracture) run by the command."""
    out = tmp_path_factory.mktemp("cli") / "quickstart"
    r = cli("run", str(EXAMPLES / "quickstart.toml"), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def test_run_equals_cli_bitwise(cli_quickstart, tmp_path):
    out = tmp_path / "py"
    result = pdfem.Case.from_file(EXAMPLES / "quickstart.toml").run(out=out, progress=False)
    assert result.summary["broken_bonds"] > 0, "the quickstart must fracture"
    final = read_final(cli_quickstart / "final.csv")
    assert np.array_equal(final["id"], np.arange(len(final["id"])))
    for key in ("position", "kind", "displacement", "max_stretch", "damage"):
        assert same_bits(result.nodes[key], final[key]), key
    for name in ("final.csv", "history.csv", "case.toml"):
        assert (out / name).read_bytes() == (cli_quickstart / name).read_bytes(), name
    # The history arrays are history.csv's columns.
    lines = (cli_quickstart / "history.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert list(result.history) == head
    for k, name in enumerate(head):
        col = np.array([float(l.split(",")[k]) for l in lines[1:]])
        assert same_bits(result.history[name], col), name
    assert result.units["time_s"] == "s" and result.units["elastic_J"] == "J"
    assert result.units["top_fy_N"] == "N" and result.units["step"] == "count"
    assert result.out == out


def test_nodes_are_not_copied():
    """Each node array wraps the run's own buffer (numpy does not own it) and is
    C-contiguous: one array per field, nothing copied on the way to Python."""
    r = pdfem.Case.from_file(EXAMPLES / "quickstart.toml").set("lattice.spacing", 1e-3)
    result = r.run(progress=False)
    assert result.out is None
    n = len(result.nodes["damage"])
    for key, arr in result.nodes.items():
        assert not arr.flags["OWNDATA"], key
        assert arr.flags["C_CONTIGUOUS"], key
        assert arr.shape[0] == n, key
    assert result.nodes["position"].shape == (n, 2)


def test_set_matches_cli_set(tmp_path):
    sets = {
        "crack.0.angle_deg": 30.0,
        "lattice.spacing": 2.0e-3,
        "model.kernel": "constant",
        "no_fail.0.radius": 0.03,
    }
    case = pdfem.Case.from_file(EXAMPLES / "dlsp.toml")
    for k, v in sets.items():
        case.set(k, v)
    args = []
    for k, v in sets.items():
        args += ["--set", f'{k}="{v}"' if isinstance(v, str) else f"{k}={v!r}"]
    out = tmp_path / "cli"
    r = cli("run", str(EXAMPLES / "dlsp.toml"), "--out", str(out), "--quiet", *args)
    assert r.returncode == 0, r.stderr
    assert (out / "case.toml").read_text() == case.text
    py = case.run(out=tmp_path / "py", progress=False)
    assert (tmp_path / "py" / "final.csv").read_bytes() == (out / "final.csv").read_bytes()
    assert py.summary["kernel"] == "constant"
    check = case.check()
    assert check["kernel"] == "constant"
    assert check["nodes"] == len(py.nodes["damage"])


def test_bad_key_raises_with_location(tmp_path):
    text = (EXAMPLES / "quickstart.toml").read_text().replace(
        "horizon = 3.0", "horizn = 3.0"
    )
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    line = next(i for i, l in enumerate(text.splitlines(), 1) if l.startswith("horizn"))
    with pytest.raises(pdfem.CaseError) as e:
        pdfem.Case.from_file(bad)
    msg = str(e.value)
    assert f"{bad}:{line}:" in msg and "lattice.horizn" in msg and "unknown field" in msg
    # The command says the same.
    r = cli("check", str(bad))
    assert r.returncode == 2 and msg in r.stderr
    # A key set from Python: refused, named, and the case left as it was.
    case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml")
    before = case.text
    with pytest.raises(pdfem.CaseError, match="solver.safetty"):
        case.set("solver.safetty", 0.5)
    assert case.text == before
    # Physics checked before any work, naming the key.
    with pytest.raises(pdfem.CaseError, match="lattice.horizon"):
        pdfem.Case.from_file(EXAMPLES / "quickstart.toml").set("lattice.horizon", 0.5).check()
    with pytest.raises(TypeError):
        case.set("lattice.spacing", object())


def test_from_dict_and_toml_agree():
    tomllib = pytest.importorskip("tomllib")
    path = EXAMPLES / "plate_tension.toml"
    a = pdfem.Case.from_dict(tomllib.loads(path.read_text())).check()
    b = pdfem.Case.from_toml(path.read_text(), str(path)).check()
    c = pdfem.Case.from_file(path).check()
    for r in (a, b):
        for k in ("nodes", "bonds", "elements", "micromodulus_c0", "solver"):
            assert r[k] == c[k], k


def test_self_containing_and_deep_dicts_are_case_errors():
    """A dict that contains itself, or one nested 100,000 deep, is refused naming the
    key (it once overflowed the interpreter's stack: SIGSEGV, no message)."""
    tomllib = pytest.importorskip("tomllib")
    d = tomllib.loads((EXAMPLES / "plate_tension.toml").read_text())
    d["solver"]["loop"] = d["solver"]
    with pytest.raises(pdfem.CaseError, match=r"solver\.loop.*nested more than"):
        pdfem.Case.from_dict(d)
    deep = {}
    inner = deep
    for _ in range(100_000):
        inner["a"] = {}
        inner = inner["a"]
    with pytest.raises(pdfem.CaseError, match="nested more than"):
        pdfem.Case.from_dict({"name": "x", "geometry": deep})
    lst = []
    lst.append(lst)
    with pytest.raises(pdfem.CaseError, match="nested more than"):
        pdfem.Case.from_file(EXAMPLES / "quickstart.toml").set("geometry.holes", lst)


def test_an_exception_from_a_python_signal_handler_stops_the_run(cli_quickstart, tmp_path):
    """A SIGALRM handler that raises: the run stops at the end of its step with a
    checkpoint, the handler's exception is what run() raises (the run's stop message
    its cause), and resume gives the uninterrupted run's bits."""
    out = tmp_path / "alarm"

    class Alarm(Exception):
        pass

    def on_alarm(signum, frame):
        raise Alarm("time is up")

    before = signal.signal(signal.SIGALRM, on_alarm)
    try:
        sender = signal_once_running(out, signal.SIGALRM)
        case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml")
        with pytest.raises(Alarm) as e:
            case.run(out=out, progress=False)
    finally:
        sender.join()
        signal.signal(signal.SIGALRM, before)
    assert "resume" in str(e.value.__cause__)
    assert (out / "checkpoint.bin").is_file()
    resumed = pdfem.resume(out, progress=False)
    final = read_final(cli_quickstart / "final.csv")
    for key in ("displacement", "damage", "max_stretch"):
        assert same_bits(resumed.nodes[key], final[key]), key


def test_threads_give_the_same_bits():
    case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml").set("lattice.spacing", 1e-3)
    one = case.run(threads=1, progress=False)
    two = case.run(threads=2, progress=False)
    for key in one.nodes:
        assert same_bits(one.nodes[key], two.nodes[key]), key
    with pytest.raises(pdfem.CaseError, match="threads"):
        case.run(threads=0, progress=False)


def signal_once_running(out: Path, sig: int) -> threading.Thread:
    """Sends `sig` to this process as soon as a run into `out` holds its lock (so its
    handlers are in place and it is stepping): a fixed delay would race a fast machine,
    where the quickstart's 2,364 steps take 0.4 s."""

    def send():
        lock = out / ".pdfem.lock"
        for _ in range(2000):
            if lock.exists():
                break
            threading.Event().wait(0.002)
        threading.Event().wait(0.02)
        os.kill(os.getpid(), sig)

    t = threading.Thread(target=send)
    t.start()
    return t


def test_keyboard_interrupt_leaves_a_resumable_checkpoint(cli_quickstart, tmp_path):
    out = tmp_path / "interrupted"
    case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml")
    # Python's own handler, or SIG_IGN where the interpreter started with SIGINT
    # ignored (a background job of a non-interactive shell).
    before = signal.getsignal(signal.SIGINT)
    sender = signal_once_running(out, signal.SIGINT)
    try:
        with pytest.raises(KeyboardInterrupt, match="resume"):
            case.run(out=out, progress=False)
    finally:
        sender.join()
    assert (out / "checkpoint.bin").is_file()
    assert not (out / "history.csv").read_text().count("\n") > 10_000
    # Python's own Ctrl-C handling is back after the run.
    assert signal.getsignal(signal.SIGINT) is before
    resumed = pdfem.resume(out, progress=False)
    final = read_final(cli_quickstart / "final.csv")
    for key in ("displacement", "damage", "max_stretch"):
        assert same_bits(resumed.nodes[key], final[key]), key
    assert (out / "history.csv").read_bytes() == (cli_quickstart / "history.csv").read_bytes()


def test_the_gil_is_released_while_the_run_steps():
    """Another Python thread keeps running during a run (it would stall for the whole
    run if the GIL were held)."""
    ticks = []
    done = threading.Event()

    def tick():
        while not done.is_set():
            ticks.append(1)
            done.wait(0.01)

    t = threading.Thread(target=tick)
    t.start()
    try:
        r = pdfem.Case.from_file(EXAMPLES / "quickstart.toml").run(progress=False)
    finally:
        done.set()
        t.join()
    wall = r.summary["wall_s"]
    # ~100 ticks a second while the run steps; a held GIL would allow about none.
    assert len(ticks) > 0.3 * wall / 0.01, (len(ticks), wall)


def test_resume_from_the_command_line_too(tmp_path):
    """A checkpoint written under Python is the command's checkpoint."""
    out = tmp_path / "x"
    case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml")
    # Once the run holds its lock, not after a fixed delay, which a fast machine beat.
    sender = signal_once_running(out, signal.SIGINT)
    try:
        with pytest.raises(KeyboardInterrupt):
            case.run(out=out, progress=False)
    finally:
        sender.join()
    r = cli("resume", str(out), "--quiet")
    assert r.returncode == 0, r.stderr


def test_unstable_run_raises_and_names_the_step(tmp_path):
    # Ten times the stable step, allowed on purpose: the energy check stops it.
    case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml").set("solver.dt", 3.2e-6)
    case.set("solver.allow_unstable_time_step", True)
    with pytest.raises(pdfem.UnstableError, match="energy balance broken.*step "):
        case.run(out=tmp_path / "u", progress=False)
    assert (tmp_path / "u" / "history.csv").is_file()
    assert isinstance(pdfem.UnstableError("x"), pdfem.RunFailed)


def test_existing_output_folder_is_refused(tmp_path):
    case = pdfem.Case.from_file(EXAMPLES / "quickstart.toml").set("lattice.spacing", 1e-3)
    case.run(out=tmp_path, progress=False)
    with pytest.raises(pdfem.CaseError, match="overwrite"):
        case.run(out=tmp_path, progress=False)
    case.run(out=tmp_path, progress=False, overwrite=True)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
