"""Design script: LQR against linear MPC on the paper's Table I interface, built in code.

Builds the design through the public API (no TOML): a 0.8815 A·m² spherical magnet
field-cooled 1 cm above one superconductor, six body force/torque actuators, Bryson weights.
It synthesizes the discrete LQR and the linear MPC, flies both from the same initial
offset on the discrete linear plant (the MPC respects the input limits by construction;
the LQR is clipped at them), and compares cost, settling, peak input and solve time.

Run headless::

    .venv/bin/python designs/design_script_lqr_vs_mpc.py --out reports/lqr_vs_mpc.png

Without the MPC module (``fpcontrol.controllers.mpc``) it compares LQR and LQI instead and
says so.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import fpcontrol as fp
from fpcontrol.design.control import ControlSettings, LQISettings, MPCSettings, WeightSettings

#: Zhu & Peck (2018), Table I ("0.8815 T" read as A·m², as Table II implies), and the
#: authors' inertia 2/5·M·(0.01905 m)² (see designs/zhu2018_table1.toml).
MOMENT_AM2 = 0.8815
MASS_KG = 0.0272
INERTIA_KG_M2 = 3.948e-6
SAMPLE_TIME_S = 1e-3


def build_design() -> fp.Design:
    """The Table I interface with six actuators and controller settings, in code."""
    eye = np.eye(3)
    actuators = [fp.Actuator(f"f{a}", "force", 0.05, eye[i]) for i, a in enumerate("xyz")]
    actuators += [fp.Actuator(f"t{a}", "torque", 2e-4, eye[i]) for i, a in enumerate("xyz")]
    interface = fp.Interface(
        fp.RigidBody(MASS_KG, [INERTIA_KG_M2] * 3),
        [fp.Magnet.from_moment([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], MOMENT_AM2, name="m1")],
        [fp.Superconductor([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], name="sc1")],
        field_cooling_position=[0.0, 0.0, 0.01],
        actuators=actuators,
    )
    bryson = {"x": 1e-4, "y": 1e-4, "z": 1e-4, "vx": 1e-2, "vy": 1e-2, "vz": 1e-2,
              "theta_x": 0.02, "theta_y": 0.02, "theta_z": 0.02,
              "omega_x": 0.5, "omega_y": 0.5, "omega_z": 0.5}
    control = ControlSettings(
        sample_time=SAMPLE_TIME_S,
        weights=WeightSettings(bryson_state_max=bryson),
        lqi=LQISettings(outputs=("x", "y", "z")),
        mpc=MPCSettings(horizon=20, min_gap=2e-3),
    )
    return fp.Design.from_interface(interface, name="table1_in_code", sample_time=SAMPLE_TIME_S,
                                    control=control)


def fly(controller, Ad, Bd, Q, R, x0, steps):
    """Closed loop on the discrete linear plant; returns states, inputs, cost and timing."""
    controller.reset()
    n, m = Bd.shape
    X = np.zeros((steps + 1, n))
    U = np.zeros((steps, m))
    X[0] = x0
    times = np.zeros(steps)
    fallbacks = 0
    for k in range(steps):
        res = controller.step(X[k])
        U[k] = res.u
        times[k] = res.solve_time
        fallbacks += bool(res.fallback)
        X[k + 1] = Ad @ X[k] + Bd @ U[k]
    cost = float(np.einsum("ki,ij,kj->", X[:-1], Q, X[:-1]) + np.einsum("ki,ij,kj->", U, R, U))
    return X, U, cost, times, fallbacks


def settling_time(t, z, tol):
    """First time after which |z| stays below tol, s (inf if never)."""
    outside = np.flatnonzero(np.abs(z) > tol)
    if outside.size == 0:
        return 0.0
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < t.size else float("inf")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="PNG to write the comparison plot to")
    p.add_argument("--steps", type=int, default=300, help="closed-loop samples (1 ms each)")
    p.add_argument("--offset-mm", type=float, default=0.2, help="initial z offset, mm")
    args = p.parse_args(argv)

    design = build_design()
    cset = fp.synthesize(design)
    for note in cset.notes:
        print(f"note: {note}")
    plant = cset.plant
    Ad, Bd = np.asarray(plant.discrete.A), np.asarray(plant.discrete.B)
    Q, R = cset.weights.Q, cset.weights.R
    second = "mpc" if "mpc" in cset else "dlqi"
    x0 = np.zeros(12)
    x0[2] = args.offset_mm * 1e-3
    x0[0] = 0.5 * args.offset_mm * 1e-3
    t = np.arange(args.steps + 1) * plant.sample_time
    lim = design.interface.input_limits

    print(f"{design.name}: sample time {plant.sample_time * 1e3:g} ms, {args.steps} steps, "
          f"initial offset x = {x0[0] * 1e3:g} mm, z = {x0[2] * 1e3:g} mm")
    print(f"{'controller':>10} {'cost_J':>12} {'t_settle_z_s':>13} {'peak_fz_N':>10} "
          f"{'fz_limit_N':>10} {'median_step_ms':>15} {'fallbacks':>9}")
    runs = {}
    for name in ("dlqr", second):
        X, U, J, times, fb = fly(cset[name], Ad, Bd, Q, R, x0, args.steps)
        runs[name] = (X, U)
        ts = settling_time(t, X[:, 2], 0.02 * abs(x0[2]))
        print(f"{name:>10} {J:12.5g} {ts:13.4g} {np.abs(U[:, 2]).max():10.4g} {lim[2]:10.4g} "
              f"{np.median(times) * 1e3:15.4g} {fb:9d}")
        if not np.all(np.abs(U) <= lim * (1 + 1e-6)):
            print(f"error: {name} exceeded the input limits", file=sys.stderr)
            return 1
    for name, c in cset.controllers.items():
        if hasattr(c, "pole_table"):
            slow = c.pole_table()[0]
            print(f"{name}: slowest closed-loop pole {slow['wn_rad_s']:.4g} rad/s, damping "
                  f"{slow['damping']:.3f}; Riccati residual {c.riccati_residual:.2e}")

    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
        for name, (X, U) in runs.items():
            ax1.plot(t * 1e3, X[:, 2] * 1e3, label=f"{name} z")
            ax1.plot(t * 1e3, X[:, 0] * 1e3, "--", label=f"{name} x")
            ax2.plot(t[:-1] * 1e3, U[:, 2], label=f"{name} fz")
        ax2.axhline(lim[2], color="k", lw=0.5)
        ax2.axhline(-lim[2], color="k", lw=0.5)
        ax1.set_ylabel("offset (mm)")
        ax2.set_ylabel("force fz (N)")
        ax2.set_xlabel("time (ms)")
        ax1.legend()
        ax2.legend()
        fig.tight_layout()
        fig.savefig(args.out, dpi=100)
        plt.close(fig)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
