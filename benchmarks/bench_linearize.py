"""Linearization: closed-form Jacobians against CasADi AD and central finite differences.

Ours
    ``fpcontrol.plant.linearization.state_matrices(..., method="closed_form")``: the paper's
    Jacobians (eqs. 11, 13-20, 37-40, 47-49) in numpy, vectorized over all magnet/image pairs.
Peer (a), "CasADi AD"
    Automatic differentiation of the one nonlinear image model (``Interface.rhs`` on the
    CasADi back end): build the SX graph of the 12-state deviation dynamics, take
    ``casadi.jacobian`` and evaluate at the equilibrium — what it costs to linearize a design.
    A second row times only the evaluation of a prebuilt Jacobian ``casadi.Function``.
Peer (b), "central FD"
    Central differences of the numpy model, all 2(12 + n_inputs) points in one batched
    ``Interface.dynamics`` call (relative step 1e-5).

Accuracy: the max absolute difference of A from CasADi AD's A over its largest entry
(``error_reference = casadi_ad``), for ours and for finite differences.

Designs: the paper's Table I (1x1) and the 16-magnet x 4-superconductor array of
``bench_model.py`` (16x4), both linearized about their field-cooled equilibrium.
"""

from __future__ import annotations

import numpy as np
from _harness import measure_interleaved, optional_import, peer_unavailable, relative_error, row
from bench_model import array16x4_interface, table1_interface

from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.linearization import casadi_jacobian_function, state_matrices

PEER_AD = "CasADi AD of the nonlinear model (build graph + jacobian + evaluate)"
PEER_AD_EVAL = "CasADi AD, prebuilt Jacobian Function (evaluate only)"
PEER_FD = "central finite differences of the numpy model (one batched call)"


def _prebuilt_ad(iface, eq):
    f = casadi_jacobian_function(iface, eq)
    z, zu = np.zeros(12), np.zeros(iface.n_inputs)
    return lambda: f(z, zu)


def _bench(label, iface, quick, casadi_ok):
    eq = find_equilibrium(iface)
    reps = 3 if quick else 15
    warm = 1 if quick else 2
    min_s = 0.002 if quick else 0.05
    fns = {
        "closed_form": lambda: state_matrices(iface, eq),
        "fd": lambda: state_matrices(iface, eq, method="finite_difference"),
    }
    if casadi_ok:
        fns["ad"] = lambda: state_matrices(iface, eq, method="casadi")
        fns["ad_eval"] = _prebuilt_ad(iface, eq)
    slow = 3 if quick else 5
    t = measure_interleaved(fns, {k: (slow if k == "ad" else reps) for k in fns},
                            {k: (1 if k == "ad" else warm) for k in fns}, min_sample_s=min_s)
    common = {"design": label, "magnets": iface.n_magnets,
              "superconductors": iface.n_superconductors, "error_reference": "casadi_ad",
              "error_kind": "max |A - A_ref| / max |A_ref|"}
    A = state_matrices(iface, eq)[0]
    A_fd = state_matrices(iface, eq, method="finite_difference")[0]
    rows = []
    if casadi_ok:
        A_ad = state_matrices(iface, eq, method="casadi")[0]
        e_ours, e_fd = relative_error(A, A_ad), relative_error(A_fd, A_ad)
        rows.append(row(f"linearize.A.{label}.closed_form.vs_casadi_ad", "s/call",
                        t["closed_form"], PEER_AD, t["ad"], ours_label="numpy closed form",
                        ours_error=e_ours, peer_error=0.0, **common))
        rows.append(row(f"linearize.A.{label}.closed_form.vs_casadi_ad_eval", "s/call",
                        t["closed_form"], PEER_AD_EVAL, t["ad_eval"],
                        ours_label="numpy closed form", ours_error=e_ours, peer_error=0.0,
                        **common))
    else:
        e_ours = e_fd = None
        na = peer_unavailable(PEER_AD, "casadi could not be imported")
        rows.append(row(f"linearize.A.{label}.closed_form.vs_casadi_ad", "s/call",
                        t["closed_form"], PEER_AD, na, ours_label="numpy closed form",
                        **common))
    rows.append(row(f"linearize.A.{label}.closed_form.vs_central_fd", "s/call",
                    t["closed_form"], PEER_FD, t["fd"], ours_label="numpy closed form",
                    ours_error=e_ours, peer_error=e_fd, **common))
    return rows


def run(quick: bool) -> list[dict]:
    """Rows for the linearization; ``quick`` uses the 1x1 design only and few repeats."""
    casadi_ok = bool(optional_import("casadi"))
    designs = [("1x1", table1_interface)]
    if not quick:
        designs.append(("16x4", array16x4_interface))
    rows = []
    for label, build in designs:
        rows += _bench(label, build(), quick, casadi_ok)
    return rows


if __name__ == "__main__":
    import json
    import sys

    for r in run(quick="--quick" in sys.argv):
        print(json.dumps({k: r[k] for k in ("name", "ours_median", "peer_median", "ratio",
                                            "ours_error", "peer_error") if k in r}))
