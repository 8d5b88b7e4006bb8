"""Controllers that leave the toolkit: the load round-trip, the .mat copy, and the C
libraries compiled with the system C compiler, loaded through ctypes and flown in the same
nonlinear closed loop as the Python controllers on every shipped design."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fpcontrol.cli import main
from fpcontrol.controllers import (
    export_c,
    export_controllers,
    load_c_controller,
    load_controllers,
    synthesize,
)
from fpcontrol.controllers.mpc import LinearMPC
from fpcontrol.design import load_design
from fpcontrol.errors import ExportError
from fpcontrol.verify.closedloop import Scenario, loop_equilibrium, simulate_closed_loop, state_from_deviation
from fpcontrol.verify.gate import requirements_of

# end-to-end: `make test-slow` (CI runs it after `make test`)
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = sorted((ROOT / "designs").glob("*.toml"))
NAMES = ("lqr", "dlqr", "lqi", "dlqi", "mpc", "nmpc")

# Samples flown per closed-loop comparison: long enough for the MPC's soft rows, the LQI's
# integrators and the NMPC's warm starts to act, short enough for CI (NMPC steps cost
# milliseconds in Python).
STEPS = {"lqr": 200, "mpc": 100, "nmpc": 40}


@pytest.fixture(scope="session")
def designs(tmp_path_factory):
    """Per shipped design: the design, its controllers and their C export (written once)."""
    cache = {}
    objects = tmp_path_factory.mktemp("objects")

    def get(path: Path):
        if path not in cache:
            d = load_design(path)
            cs = synthesize(d)
            out = export_c(cs, tmp_path_factory.mktemp(d.name) / "c")
            cache[path] = (d, cs, out, objects)
        return cache[path]

    return get


def _scenario(design, cs, steps):
    req = requirements_of(design)
    eq = loop_equilibrium(cs.plant)
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)], eq)
    ref = cs.reference if req.reference is None else req.reference
    return Scenario(duration=steps * cs.plant.sample_time, x0=x0, reference=ref,
                    delay_samples=req.delay_samples)


def _fly(design, cs, ctrl, scen):
    return simulate_closed_loop(design.model, cs.plant, ctrl, scen, integrator="rk4", substeps=1,
                                linear_prediction=False)


def _python_twin(cs, name):
    """The Python controller the C library equals: the design's, with the MPC solved by DAQP
    (the QP solver compiled into the C library; docs/export.md says why)."""
    c = cs[name]
    if name == "mpc":
        return LinearMPC(c.problem, "daqp", max_iterations=c.max_iterations, name="mpc")
    return c


def _kind(name):
    return "lqr" if name not in ("mpc", "nmpc") else name


def _load(designs, path, name, **kw):
    d, cs, out, objects = designs(path)
    return load_c_controller(out, name, design=d, casadi_opt="-O0", **kw), d, cs


# ---------------------------------------------------------------------------- load round trip
@pytest.mark.parametrize("path", DESIGNS, ids=lambda p: p.stem)
def test_loaded_controllers_step_like_the_exported_ones_over_a_closed_loop(path, tmp_path, designs):
    d, cs, _, _ = designs(path)
    out = export_controllers(cs, tmp_path / "export")
    loaded = load_controllers(out)
    assert set(loaded.controllers) == set(cs.controllers)
    assert loaded.design_sha256 is not None and loaded.format_version == 1
    lim = np.asarray(d.model.input_limits)
    for name in cs.controllers:
        steps = STEPS[_kind(name)] // 3
        run = _fly(d, cs, cs[name], _scenario(d, cs, steps))
        twin = loaded[name]
        twin.reset()
        ref = run.reference
        for k in range(len(run.u_command)):
            x = run.x[k] if name == "nmpc" else run.dx[k]
            u = twin.step(x, ref).u
            # 1e-12 of the input range: the loaded controller is rebuilt from the same numbers
            # by the same code, so only a change of the data would show
            assert np.max(np.abs(u - run.u_command[k]) / (2 * lim)) <= 1e-12, (name, k)


def test_mat_copy_reads_back_the_same_matrices(tmp_path, designs):
    from scipy.io import loadmat

    d, cs, _, _ = designs(ROOT / "designs" / "zhu2018_table1.toml")
    out = export_controllers(cs, tmp_path / "export")
    mat = loadmat(out / "controllers.mat")
    npz = np.load(out / "controllers.npz")
    for key in ("dlqr/K", "dlqi/K_i", "mpc/A", "mpc/P", "nmpc/terminal_weight"):
        ctrl, matrix = key.split("/")
        got = mat[ctrl][matrix][0, 0]
        np.testing.assert_array_equal(got.reshape(npz[key].shape), npz[key])  # a copy, bit for bit
    np.testing.assert_array_equal(mat["plant"]["Ad"][0, 0], np.asarray(cs.plant.discrete.A))


def test_load_refuses_other_format_versions_and_changed_designs(tmp_path, designs):
    d, cs, _, _ = designs(ROOT / "designs" / "zhu2018_table1.toml")
    out = export_controllers(cs, tmp_path / "export")
    doc = json.loads((out / "controllers.json").read_text())
    doc["format_version"] = 99
    (out / "controllers.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match="format_version = 99.*reads format_version 1"):
        load_controllers(out)
    out = export_controllers(cs, tmp_path / "export2")
    (out / "design.toml").write_text((out / "design.toml").read_text() + "\n# edited\n")
    with pytest.raises(ExportError, match="does not match design_sha256"):
        load_controllers(out)
    out = export_controllers(cs, tmp_path / "export3")
    other = load_design(ROOT / "designs" / "lab_gravity.toml")
    with pytest.raises(ExportError, match="exported from design 'zhu2018_table1'"):
        load_controllers(out, design=other)
    with pytest.raises(ExportError, match="no controller 'pid'"):
        load_controllers(out, names=["pid"])


# ---------------------------------------------------------------------------- C == Python
def _declares(path: Path, name: str) -> bool:
    """Whether the design file declares the controller (the LQR family always; MPC and NMPC
    where [control.mpc] / [control.nmpc] are: a free target has no NMPC, the capture design
    no station-keeping MPC); read from the TOML, so collection builds no model."""
    import tomllib

    return name not in ("mpc", "nmpc") or name in tomllib.loads(path.read_text()).get("control", {})


CASES = [(p, n) for p in DESIGNS for n in NAMES if _declares(p, n)]


@pytest.mark.parametrize("path,name", CASES, ids=[f"{p.stem}-{n}" for p, n in CASES])
def test_c_library_flies_the_same_closed_loop_as_the_python_controller(path, name, designs):
    c, d, cs = _load(designs, path, name)
    py = _python_twin(cs, name)
    scen = _scenario(d, cs, STEPS[_kind(name)])
    a = _fly(d, cs, py, scen)
    b = _fly(d, cs, c, scen)
    assert c.precision_bytes == 8
    lim = np.asarray(d.model.input_limits)
    diff = np.max(np.abs(a.u_command - b.u_command) / (2 * lim))
    # the bounds: 1e-9 of the input range for LQR/MPC (exact laws, exact active-set
    # QP), 1e-6 for the NMPC (its condensing sums in another order than numpy's BLAS)
    assert diff <= (1e-6 if name == "nmpc" else 1e-9), f"{d.name} {name}: worst input difference {diff:.3g}"
    assert a.status == b.status and len(a.t) == len(b.t)
    if _kind(name) == "lqr":  # the Python gain law flies batched and records no statuses
        assert {s.value for s in b.controller_statuses} == {"closed_form"}
    else:
        assert [s.value for s in a.controller_statuses] == [s.value for s in b.controller_statuses]
    ma, mb = vars(a.metrics), vars(b.metrics)
    for key, va in ma.items():
        vb = mb[key]
        if isinstance(va, float | np.ndarray):
            # the inputs agree to 1e-6 of their range at worst: every metric to 1e-5 relative
            np.testing.assert_allclose(vb, va, rtol=1e-5, atol=1e-12, err_msg=key)
        else:
            assert va == vb, key


@pytest.mark.parametrize("path", DESIGNS, ids=lambda p: p.stem)
def test_single_precision_library_passes_the_design_requirements(path, designs):
    """The float build of the [requirements] controller, through the gate itself: margins of
    its compiled-in law, the nominal nonlinear run, every threshold (no Monte Carlo, no
    manoeuvre: those are `fpcontrol check --exported`'s, run on the double build below)."""
    from fpcontrol.commands.export import exported_policy
    from fpcontrol.verify.gate import verify_design

    d, cs, out, _ = designs(path)
    req = requirements_of(d)
    c = load_c_controller(out, req.controller, design=d, single=True)
    assert c.precision_bytes == 4
    entry = next(e for e in json.loads((out / "fpcontrol_c.json").read_text())["controllers"]
                 if e["name"] == req.controller)
    verdict = verify_design(d, controller=exported_policy(c, entry), controllers=cs, monte_carlo=False,
                            maneuver=False)
    failed = [(r.name, r.measured, r.threshold) for r in verdict.results if not r.passed]
    assert verdict.results and not failed, failed
    ref = cs.reference if req.reference is None else req.reference
    eq = loop_equilibrium(cs.plant)
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)], eq)
    scen = Scenario(duration=0.2 * req.duration, x0=x0, reference=ref, delay_samples=req.delay_samples)
    single = _fly(d, cs, c, scen)
    double = _fly(d, cs, cs[req.controller], scen)
    diff = np.max(np.abs(single.u_command - double.u_command) / (2 * np.asarray(d.model.input_limits)))
    # single precision: unit round-off 6e-8 on states and gains spanning eight decades; the
    # measured worst over the whole requirement run is 6e-8 of the range (docs/export.md),
    # the bound leaves a factor 100
    assert diff < 1e-5, f"worst single-precision input difference {diff:.3g} of the range"


def _no_basin(monkeypatch):
    """Table I declares the capture-basin requirements, whose 225-state atlas a stepped C
    controller flies one run at a time (minutes); these tests are about the C library in the
    gate's margins, nominal run and Monte Carlo, and tests/test_basin.py covers the basin."""
    import fpcontrol.verify.basin as basin

    monkeypatch.setattr(basin, "judge_basin", lambda design, cs, req, campaign=None: (None, None, []))


def test_check_exported_gates_the_single_precision_library(designs, capsys, monkeypatch):
    _no_basin(monkeypatch)
    path = ROOT / "designs" / "zhu2018_table1.toml"
    d, cs, out, _ = designs(path)
    code = main(["check", str(path), "--exported", str(out), "--c-precision", "float", "--runs", "2"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "exported C dlqr (float precision)" in text and "passed" in text
    # the Monte Carlo flew too (two runs: the gate's path, not its statistics)
    assert "min_pass_rate_pct" in text and "2 runs" in text


def test_c_controller_pickles_as_its_library_and_refuses_a_changed_file(tmp_path, designs):
    """Campaign workers receive the C controller pickled: the same library, loaded again."""
    import pickle

    c, d, cs = _load(designs, ROOT / "designs" / "zhu2018_table1.toml", "dlqi")
    lib = tmp_path / "libfpcontrol.so"
    shutil.copy2(c.library, lib)
    from fpcontrol.controllers.export import CController

    c = CController(lib, c.entry)
    twin = pickle.loads(pickle.dumps(c))
    assert twin.library == lib and twin.kind == "lqr"
    x = np.r_[1e-5, -2e-5, 3e-5, np.zeros(9)]
    c.reset()
    a = [c.step(x).u for _ in range(3)]  # the integrators act: three different inputs
    twin.reset()
    b = [twin.step(x).u for _ in range(3)]
    np.testing.assert_array_equal(np.array(a), np.array(b))  # one library, one law: bit for bit
    state = pickle.dumps(c)
    lib.write_bytes(lib.read_bytes() + b"\0")
    with pytest.raises(ExportError, match="changed since it was loaded"):
        pickle.loads(state)


def test_check_exported_fails_a_broken_exported_controller(tmp_path, designs, capsys, monkeypatch):
    """The gate flies the C code: a library whose gain is wrong fails the design."""
    _no_basin(monkeypatch)
    path = ROOT / "designs" / "zhu2018_table1.toml"
    d, cs, out, _ = designs(path)
    broken = tmp_path / "c"
    shutil.copytree(out, broken, ignore=shutil.ignore_patterns("build-*"))
    law = broken / "dlqr" / "fpcontrol_step.c"
    text = law.read_text()
    assert "uu[i] = ff - fb - in;" in text
    law.write_text(text.replace("uu[i] = ff - fb - in;", "uu[i] = ff + fb - in;"))  # positive feedback
    code = main(["check", str(path), "--exported", str(broken), "--no-monte-carlo"])
    text = capsys.readouterr()
    assert code == 1, text.out + text.err


def test_check_exported_refuses_an_export_of_another_design(designs, capsys):
    _, _, out, _ = designs(ROOT / "designs" / "zhu2018_table1.toml")
    code = main(["check", str(ROOT / "designs" / "lab_gravity.toml"), "--exported", str(out),
                 "--no-monte-carlo"])
    err = capsys.readouterr().err
    assert code == 2 and "exported from design 'zhu2018_table1'" in err


# ---------------------------------------------------------------------------- the command
def test_export_command_writes_a_library_that_make_builds(tmp_path, capsys):
    if shutil.which("make") is None:
        pytest.fail("make is needed: the issue's acceptance is `make -C out`")
    out = tmp_path / "out"
    code = main(["export", str(ROOT / "designs" / "zhu2018_table1.toml"), "--c", str(out), "--no-build",
                 "--out", str(tmp_path / "loadable")])
    assert code == 0, capsys.readouterr().err
    r = subprocess.run(["make", "-C", str(out), "-j2", "CASADI_CFLAGS=-O0"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "fpcontrol_c.json").read_text())
    for e in doc["controllers"]:
        lib = out / e["name"]
        assert (lib / "libfpcontrol.so").is_file() and (lib / "libfpcontrol.a").is_file()
    from fpcontrol.controllers.export import CController

    entry = next(e for e in doc["controllers"] if e["name"] == "dlqr")
    c = CController(out / "dlqr" / "libfpcontrol.so", entry)
    py = load_controllers(tmp_path / "loadable")["dlqr"]
    x = np.r_[1e-5, -1e-5, 2e-5, np.zeros(9)]
    np.testing.assert_allclose(c.step(x).u, py.step(x).u, rtol=0, atol=1e-15)  # round-off of one dot product


def test_export_of_an_undeclared_controller_is_bad_input(tmp_path, capsys):
    text = (ROOT / "designs" / "zhu2018_table1.toml").read_text()
    start = text.index("[control.nmpc]")
    end = text.index("[requirements]")
    design = tmp_path / "no_nmpc.toml"
    design.write_text(text[:start] + text[end:])
    code = main(["export", str(design), "--c", str(tmp_path / "c"), "--controller", "nmpc", "--no-build"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--controller 'nmpc' is not a controller this design declares" in err and "[control.nmpc]" in err
    assert not (tmp_path / "c").exists()  # nothing half-written


def test_missing_compiler_is_an_environment_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc, gcc, clang
    monkeypatch.delenv("CC", raising=False)
    code = main(["export", str(ROOT / "designs" / "zhu2018_table1.toml"), "--c", str(tmp_path / "c"),
                 "--controller", "dlqr"])
    err = capsys.readouterr().err
    assert code == 3
    assert "no C compiler" in err and "apt-get install gcc" in err


def test_missing_daqp_sources_are_an_environment_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FPCONTROL_DAQP_SOURCE", str(tmp_path / "nowhere.tar.gz"))
    code = main(["export", str(ROOT / "designs" / "zhu2018_table1.toml"), "--c", str(tmp_path / "c"),
                 "--controller", "mpc", "--no-build"])
    err = capsys.readouterr().err
    assert code == 3 and "pip download daqp==" in err
    assert not (tmp_path / "c").exists()


def test_c_library_refuses_non_finite_input(designs):
    c, d, cs = _load(designs, ROOT / "designs" / "zhu2018_table1.toml", "mpc")
    with pytest.raises(ExportError, match="refused the step"):
        c.step(np.full(12, np.nan))
    with pytest.raises(ExportError, match="refused the step"):
        c.step(np.zeros(12), np.r_[0, 0, 0, 1e-3, np.zeros(8)])  # a moving reference


def test_c_library_allocates_within_its_static_arena(designs):
    for name in ("mpc", "nmpc"):
        c, d, cs = _load(designs, ROOT / "designs" / "cubesat_docking.toml", name)
        scen = _scenario(d, cs, 5)
        _fly(d, cs, c, scen)
        assert 0 < c.arena_peak_bytes <= c.arena_bytes


def test_stack_usage_sums_the_frames_of_the_deepest_chain_also_from_cached_objects(designs, tmp_path):
    """-fstack-usage/-fcallgraph-info: the worst chain of fpcontrol_step goes into DAQP, its
    figure is the sum of the .su frames along it, and a build from the object cache (DAQP's
    objects reused) gives the same figure."""
    from fpcontrol.controllers.export import compile_library, stack_usage

    _, _, out, _ = designs(ROOT / "designs" / "zhu2018_table1.toml")
    flags = ("-fstack-usage", "-fcallgraph-info=su")
    cache = tmp_path / "objects"
    first = stack_usage(compile_library(out / "mpc", extra_flags=flags, build_dir=tmp_path / "a",
                                        object_cache=cache).parent)
    again = stack_usage(compile_library(out / "mpc", extra_flags=flags, build_dir=tmp_path / "b",
                                        object_cache=cache).parent)
    assert again == first
    assert first.path[0] == "fpcontrol_step" and any(f.startswith("daqp_") for f in first.path), first.path
    frames = {}
    for su in (tmp_path / "a").glob("*.su"):
        for line in su.read_text().splitlines():
            where, size, kind = line.split("\t")
            frames[where.split(":")[-1]] = max(frames.get(where.split(":")[-1], 0), int(size))
    assert first.worst_path_bytes == sum(frames[f] for f in first.path) > 0
    assert not first.dynamic


def test_c_libraries_take_no_heap(designs):
    """No heap in the step: the compiled libraries import no allocator at all (DAQP's
    malloc/calloc/free go to the static arena; fpcontrol's and CasADi's C use static buffers)."""
    nm = shutil.which("nm")
    if nm is None:
        pytest.fail("nm (binutils, beside the C compiler) is needed to list the library's imports")
    for name in ("dlqi", "mpc", "nmpc"):
        c, _, _ = _load(designs, ROOT / "designs" / "zhu2018_table1.toml", name)
        r = subprocess.run([nm, "-D", "--undefined-only", str(c.library)], capture_output=True, text=True,
                           check=True)
        imported = {line.split()[-1].split("@")[0] for line in r.stdout.splitlines() if line.strip()}
        assert "memcpy" in imported or "memset" in imported or name == "dlqi", imported  # nm did list
        heap = imported & {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}
        assert not heap, f"{name}: the library imports {sorted(heap)}"


def test_environment_variable_of_the_sources_is_honoured(tmp_path, monkeypatch):
    from fpcontrol.controllers.export.sources import daqp_search_paths, find_daqp_sources

    found = find_daqp_sources()
    assert found.name.startswith("daqp-") and any(found.parent == p for p in daqp_search_paths()) \
        or os.environ.get("FPCONTROL_DAQP_SOURCE")
    monkeypatch.setenv("FPCONTROL_DAQP_SOURCE", str(found))
    assert find_daqp_sources() == found


def test_c_export_refuses_another_format_version(tmp_path, designs):
    d, cs, out, _ = designs(ROOT / "designs" / "zhu2018_table1.toml")
    copy = tmp_path / "c"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("build-*", "mpc", "nmpc"))
    doc = json.loads((copy / "fpcontrol_c.json").read_text())
    doc["format_version"] = 0
    (copy / "fpcontrol_c.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match="format_version = 0, this fpcontrol reads format_version 1"):
        load_c_controller(copy, "dlqr")
