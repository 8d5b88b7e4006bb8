import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

DESIGNS = sorted((ROOT / "designs").glob("*.toml"))


@pytest.fixture(params=DESIGNS, ids=[p.stem for p in DESIGNS])
def design_path(request):
    return request.param


@pytest.fixture(scope="session")
def table1_pipeline():
    """Every result of the pipeline on Table I, once per session (display and plot tests):
    design, plant, modes, envelope, controllers and a verdict with a 4-run Monte Carlo that
    kept its envelopes over time."""
    import fpcontrol

    design = fpcontrol.load_design(ROOT / "designs" / "zhu2018_table1.toml")
    plant = fpcontrol.linearize(design.interface, sample_time=design.sample_time)
    controllers = fpcontrol.synthesize(design, plant)
    verdict = fpcontrol.verify_design(design, runs=4, controllers=controllers, maneuver=False,
                                      bands=50)
    return {"design": design, "plant": plant, "modes": fpcontrol.modal_analysis(plant),
            "envelope": fpcontrol.validity_envelope(design.interface, n=21),
            "controllers": controllers, "verdict": verdict}


def default_sigint():
    """``preexec_fn`` of a child the test interrupts: SIGINT back to its default action.

    A job started in the background of a non-interactive shell (``make test &``, some CI
    runners) inherits SIGINT *ignored*, and Python then installs no KeyboardInterrupt handler:
    the child would run to its end and the Ctrl-C tests would measure nothing."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
