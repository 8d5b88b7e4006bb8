"""Exported C controllers against the Python controllers they equal, in closed loop.

Problem
    Every shipped design (the Table I design only, LQR and MPC, in a quick run), each
    controller exported with ``fpcontrol.controllers.export_c`` and compiled by the system C
    compiler (``-O2``; the CasADi-generated NMPC functions ``-O1``), flown through ctypes in
    the nonlinear closed loop of ``fpcontrol.verify.closedloop`` (RK4, one substep) from the
    design's ``[requirements]`` initial condition, with its reference and delay.
Ours
    The C step, timed inside the library (``-DFPCONTROL_TIMING``: ``clock_gettime`` around
    ``fpcontrol_step``, so ctypes is not counted), over a 10 000-step closed loop (300 in a
    quick run): median, IQR, p99 and max; the worst solver iterations of any step; the
    stack of ``fpcontrol_step``'s deepest call chain from GCC's ``-fcallgraph-info=su``
    (static frames summed along the chain) and the peak of the solver's static arena.
Peer
    The Python controller the C library equals (the MPC solved by DAQP, as in C), stepped
    in the *same* closed loop on the same states as the C library that flies it, for the
    loop's first steps (LQR 10 000, MPC 2 000, NMPC 300; quick: 100), its step timed by
    ``perf_counter`` inside ``step`` (``StepResult.solve_time``).
Accuracy
    ``ours_error``: the largest input difference C − Python over those steps, as a share of
    the input range (2 × limit), double precision; ``float_error``: the same for the library
    built with ``-DFPCONTROL_FLOAT=float``, flown in its own closed loop (LQR 2 000, MPC
    1 000, NMPC 300 steps) against the Python controller flown alone. ``peer_error`` is 0
    by definition (the Python controller is the reference).

The QP route row (``export.mpc_route``) says why the C MPC compiles DAQP rather than
OSQP's code generation: on the same MPC problem it times Python OSQP (the design's solver)
against Python DAQP, and measures how far OSQP's inputs move when adaptive rho is off, as
OSQP's embedded mode 1 (vector updates only, no refactorization) must run it; in a full
run it also generates and compiles OSQP's embedded code (files, size, compile time).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from _harness import row

from fpcontrol.controllers import export_c, synthesize
from fpcontrol.controllers.export import CController, compile_library, stack_usage
from fpcontrol.controllers.mpc import LinearMPC
from fpcontrol.design import load_design
from fpcontrol.verify.closedloop import Scenario, loop_equilibrium, simulate_closed_loop, state_from_deviation
from fpcontrol.verify.gate import requirements_of

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ("zhu2018_table1", "lab_gravity", "cubesat_docking")
PEER = "Python step (fpcontrol, same controller)"


class _Tee:
    """The C library flying the loop, with the Python controller stepped beside it.

    Every step the C library's input is applied; for the first ``n_python`` steps the
    Python controller steps on the same state and reference, its input compared and its
    time kept. The C step's time is measured inside the library.
    """

    def __init__(self, c, python, n_python: int, span):
        self.c, self.py, self.n_python = c, python, int(n_python)
        self.span = np.asarray(span, dtype=float)
        self.name = c.name
        self.sample_time = c.sample_time
        self.accepts_full_state = c.accepts_full_state
        self.reset()

    def reset(self):
        self.c.reset()
        self.py.reset()
        self.c_times, self.py_times, self.iterations = [], [], []
        self.worst = 0.0

    def step(self, x, reference=None):
        res = self.c.step(x, reference)
        self.c_times.append(self.c.last_step_ns * 1e-9)
        self.iterations.append(res.iterations)
        if len(self.py_times) < self.n_python:
            ref = self.py.step(np.array(x, dtype=float), reference)
            self.py_times.append(ref.solve_time)
            self.worst = max(self.worst, float(np.max(np.abs(res.u - ref.u) / self.span)))
        return res


class _Timed:
    """A Python controller whose steps' times are kept (the QP route row)."""

    def __init__(self, ctrl):
        self.c = ctrl
        self.name = ctrl.name
        self.sample_time = ctrl.sample_time
        self.times = []

    def reset(self):
        self.c.reset()

    def step(self, x, reference=None):
        res = self.c.step(x, reference)
        self.times.append(res.solve_time)
        return res


def _scenario(design, cs, steps):
    req = requirements_of(design)
    eq = loop_equilibrium(cs.plant)
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)], eq)
    ref = cs.reference if req.reference is None else req.reference
    return Scenario(duration=steps * cs.plant.sample_time, x0=x0, reference=ref,
                    delay_samples=req.delay_samples)


def _fly(design, cs, ctrl, steps):
    return simulate_closed_loop(design.model, cs.plant, ctrl, _scenario(design, cs, steps),
                                integrator="rk4", substeps=1, linear_prediction=False)


def _stats(times):
    t = np.asarray(times, dtype=float)
    q1, q3 = np.percentile(t, [25, 75])
    return {"median": float(np.median(t)), "spread": float(q3 - q1), "repeats": int(t.size),
            "p99": float(np.percentile(t, 99)), "max": float(t.max()), "spread_kind": "iqr"}


def _twin(cs, name):
    c = cs[name]
    if name == "mpc":
        return LinearMPC(c.problem, "daqp", max_iterations=c.max_iterations, name="mpc")
    return c


def _steps(name, quick):
    """Steps of the C loop, of the Python controller beside it, of the float build's loop."""
    if quick:
        return 300, 100, 0
    kind = name if name in ("mpc", "nmpc") else "lqr"
    python = {"lqr": 10_000, "mpc": 2000, "nmpc": 300}[kind]
    single = {"lqr": 2000, "mpc": 1000, "nmpc": 300}[kind]
    return 10_000, python, single


def _controller_rows(design_name, names, quick, work: Path, objects: Path):
    d = load_design(ROOT / "designs" / f"{design_name}.toml")
    cs = synthesize(d, mpc="mpc" in names, nmpc="nmpc" in names)
    out = export_c(cs, work / design_name, controllers=names)
    doc = {e["name"]: e for e in json.loads((out / "fpcontrol_c.json").read_text())["controllers"]}
    span = 2.0 * np.asarray(d.model.input_limits)
    rows = []
    for name in names:
        n_c, n_py, n_float = _steps(name, quick)
        t0 = time.perf_counter()
        build = out / name / "build-bench"
        lib = compile_library(out / name, timing=True, extra_flags=("-fstack-usage", "-fcallgraph-info=su"),
                              build_dir=build, object_cache=objects)
        compile_s = time.perf_counter() - t0
        c = CController(lib, doc[name])
        tee = _Tee(c, _twin(cs, name), n_py, span)
        c_run = _fly(d, cs, tee, n_c)
        float_err = None
        if n_float:
            flib = compile_library(out / name, single=True, casadi_opt="-O0", object_cache=objects)
            f_run = _fly(d, cs, CController(flib, doc[name]), n_float)
            py_run = _fly(d, cs, _twin(cs, name), n_float)
            k = min(len(py_run.u_command), len(f_run.u_command))
            float_err = float(np.max(np.abs(f_run.u_command[:k] - py_run.u_command[:k]) / span))
        stack = stack_usage(build)
        ours, peer = _stats(tee.c_times), _stats(tee.py_times)
        rows.append(row(
            f"export.step.{design_name}.{name}.c.vs_python", "s/step", ours, PEER, peer,
            ours_label=f"C library ({doc[name]['kind']}, {doc[name]['solver']})",
            ours_error=tee.worst, peer_error=0.0,
            error_reference="the Python controller's input on the same state of the same closed loop "
                            "(share of the input range)",
            error_kind="max |u_C - u_Python| / (2 u_max)",
            design=design_name, controller=name, kind=doc[name]["kind"], c_steps=len(tee.c_times),
            python_steps=len(tee.py_times), float_steps=n_float, c_p99_s=ours["p99"], c_max_s=ours["max"],
            python_p99_s=peer["p99"], python_max_s=peer["max"],
            worst_iterations=int(max(tee.iterations) if tee.iterations else 0),
            stack_bytes=int(stack.worst_path_bytes), stack_dynamic=bool(stack.dynamic),
            stack_path=" > ".join(stack.path[:6]),
            arena_peak_bytes=int(c.arena_peak_bytes), arena_bytes=int(c.arena_bytes),
            float_error=float_err, compile_s=round(compile_s, 2),
            c_outcome=c_run.status.value,
        ))
    return rows


def _route_row(quick, work: Path):
    """DAQP (exact, chosen) against OSQP (the design's solver, code generation possible)."""
    import osqp

    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    cs = synthesize(d, nmpc=False)
    mpc = cs["mpc"]
    n = 100 if quick else 1000
    daqp_c = _Timed(LinearMPC(mpc.problem, "daqp", max_iterations=mpc.max_iterations))
    osqp_c = _Timed(LinearMPC(mpc.problem, "osqp", max_iterations=mpc.max_iterations))
    from fpcontrol.controllers._qp import OSQP_SETTINGS

    fixed = LinearMPC(mpc.problem, "osqp", max_iterations=mpc.max_iterations,
                      osqp_settings={**OSQP_SETTINGS, "adaptive_rho": False})
    runs = {k: _fly(d, cs, c, n) for k, c in (("daqp", daqp_c), ("osqp", osqp_c), ("fixed", fixed))}
    lim = 2.0 * np.asarray(d.model.input_limits)
    osqp_vs_daqp = float(np.max(np.abs(runs["osqp"].u_command - runs["daqp"].u_command) / lim))
    fixed_vs_adaptive = float(np.max(np.abs(runs["fixed"].u_command - runs["osqp"].u_command) / lim))
    extra = {}
    if not quick:
        import subprocess

        be = osqp_c.c._backend
        solver = osqp.OSQP()
        solver.setup(be._P, be.q, be._A, be.l, be.u, **be._opts)
        folder = work / "osqp_codegen"
        solver.codegen(str(folder), parameters="vectors", force_rewrite=True)
        files = [p for p in folder.rglob("*") if p.suffix in (".c", ".h")]
        t0 = time.perf_counter()
        srcs = [str(p) for p in folder.rglob("*.c") if "pywrapper" not in str(p) and "example" not in p.name]
        incs = sorted({f"-I{p.parent}" for p in folder.rglob("*.h")})
        with tempfile.TemporaryDirectory() as tmp:
            r = subprocess.run(["cc", "-O2", "-c", *incs, *srcs], cwd=tmp, capture_output=True, text=True)
        extra = {"osqp_codegen_files": len(files), "osqp_codegen_bytes": sum(p.stat().st_size for p in files),
                 "osqp_codegen_compile_s": round(time.perf_counter() - t0, 2),
                 "osqp_codegen_compiled": r.returncode == 0}
    ours, peer = _stats(daqp_c.times), _stats(osqp_c.times)
    return row("export.mpc_route.zhu2018_table1.daqp.vs_osqp", "s/step", ours,
               "OSQP (the design's MPC solver; code generation in embedded mode 1)", peer,
               ours_label="DAQP, condensed QP (compiled into the C MPC)",
               ours_error=0.0, peer_error=osqp_vs_daqp,
               error_reference="DAQP's exact solution of the same QP (share of the input range)",
               error_kind="max |u - u_DAQP| / (2 u_max) over the closed loop",
               osqp_fixed_rho_vs_adaptive=fixed_vs_adaptive, steps=n, **extra)


def run(quick: bool = False) -> list[dict]:
    work = Path(tempfile.mkdtemp(prefix="fpcontrol-bench-export-"))
    objects = work / "objects"
    rows = []
    plan = {"zhu2018_table1": ("dlqr", "mpc")} if quick else {
        name: ("lqr", "dlqr", "lqi", "dlqi", "mpc", "nmpc") for name in DESIGNS}
    for design_name, names in plan.items():
        rows += _controller_rows(design_name, names, quick, work, objects)
    rows.append(_route_row(quick, work))
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return rows


def _us(v) -> str:
    return "—" if v is None else f"{v * 1e6:.3g}"


def summary_markdown(rows: list[dict]) -> str:
    """The per-controller table of ``RESULTS.md`` (the extra keys of the step rows) and the
    QP route's figures.

    Parameters
    ----------
    rows : list of dict
        This module's rows.
    """
    steps = [r for r in rows if r["name"].startswith("export.step.")]
    lines = ["Per controller (C step timed inside the library over the closed loop of `C steps`; "
             "Python step by `perf_counter` inside `step`, on the same states of that loop; |Δu| as "
             "a share of the input range 2·u_max, the float build in its own loop; stack: GCC "
             "`-fcallgraph-info=su`, static frames summed along the deepest call chain of "
             "`fpcontrol_step`; arena: peak use of the solver's static arena):", "",
             "| design | controller | C steps | C median (µs) | C p99 (µs) | C max (µs) | Python steps "
             "| Python median (µs) | Python p99 (µs) | ratio | worst iterations | stack (B) "
             "| arena peak / size (B) | \\|Δu\\| double | \\|Δu\\| float |",
             "|" + "---|" * 15]
    for r in steps:
        ferr = "—" if r.get("float_error") is None else f"{r['float_error']:.2g}"
        stack = f"{r['stack_bytes']}{' (dynamic: a lower bound)' if r.get('stack_dynamic') else ''}"
        lines.append(
            f"| {r['design']} | {r['controller']} | {r['c_steps']} | {_us(r['ours_median'])} | "
            f"{_us(r['c_p99_s'])} | {_us(r['c_max_s'])} | {r['python_steps']} | {_us(r['peer_median'])} | "
            f"{_us(r['python_p99_s'])} | {r['ratio']:.3g}× | {r['worst_iterations']} | {stack} | "
            f"{r['arena_peak_bytes']} / {r['arena_bytes']} | {r['ours_error']:.2g} | {ferr} |")
    for r in rows:
        if r["name"].startswith("export.mpc_route."):
            text = (f"\nQP route (Table I MPC, {r['steps']} closed-loop steps): "
                    f"DAQP {_us(r['ours_median'])} µs against OSQP {_us(r['peer_median'])} µs per step "
                    f"({r['ratio']:.3g}×); OSQP's inputs "
                    f"{r['peer_error']:.2g} of the range from the exact QP; adaptive rho off (as OSQP's "
                    f"embedded mode 1 must run) moves them by {r['osqp_fixed_rho_vs_adaptive']:.2g}")
            if "osqp_codegen_files" in r:
                text += (f"; OSQP's code generation: {r['osqp_codegen_files']} files, "
                         f"{r['osqp_codegen_bytes'] / 1e3:.0f} kB, "
                         f"compiled in {r['osqp_codegen_compile_s']} s "
                         f"({'ok' if r['osqp_codegen_compiled'] else 'failed'})")
            lines.append(text + ".")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    import sys

    for r in run(quick="--quick" in sys.argv):
        print(json.dumps(r))
