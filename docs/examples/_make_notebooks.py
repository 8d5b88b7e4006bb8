"""Write the example notebooks from their cells (run: python examples/_make_notebooks.py).

The notebooks are stored without outputs; the test suite (tests/test_notebooks.py) and
`make docs` execute them, so an example that stops working fails the build.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).parent

BOOKS = {
    "01_table1_modes.ipynb": [
        new_markdown_cell(
            "# Table I of the paper: the pinned magnet's six modes\n\n"
            "Zhu & Peck (2018), Table I: one magnet field-cooled 1 cm above one superconductor, no "
            "gravity. We load the shipped design, linearize about the field-cooling equilibrium and "
            "compare the natural frequencies with the paper's Table II (under the authors' "
            "convention, `convention=\"zhu2018\"`)."),
        new_code_cell(
            "import fpcontrol\n\n"
            "design = fpcontrol.load_design('../../designs/zhu2018_table1.toml')\n"
            "design"),
        new_code_cell(
            "plant = fpcontrol.linearize(design.interface, sample_time=design.sample_time)\n"
            "modes = fpcontrol.modal_analysis(plant)\n"
            "print(modes.table())"),
        new_code_cell(
            "paper = fpcontrol.modal_analysis(fpcontrol.linearize(design.interface, convention='zhu2018'))\n"
            "print('distinct frequencies, rad/s:', paper.distinct_frequencies_rad_s().round(4))\n"
            "# the paper's Table II lists 146.37, 103.50, 73.19 rad/s (and a rigid yaw mode)\n"
            "assert abs(paper.distinct_frequencies_rad_s()[0] - 146.37) < 0.01"),
        new_code_cell("fpcontrol.plot.modes(modes)"),
        new_markdown_cell(
            "Where is the linear model good? The validity envelope gives, per axis, the "
            "perturbation at which the linear force or torque is 1 % / 5 % off the image model."),
        new_code_cell(
            "envelope = fpcontrol.validity_envelope(design.interface, n=41)\n"
            "fpcontrol.plot.envelope(envelope)"),
    ],
    "02_lab_gravity_design_and_verify.ipynb": [
        new_markdown_cell(
            "# Designing and verifying the lab set-up\n\n"
            "The magnet of Table I released in 1 g sags to a new equilibrium. We synthesize the "
            "design's controllers, verify the declared one on the nonlinear image model (margins, "
            "nominal run, a small Monte Carlo) and look at the run."),
        new_code_cell(
            "import fpcontrol\n\n"
            "design = fpcontrol.load_design('../../designs/lab_gravity.toml')\n"
            "plant = fpcontrol.linearize(design.interface, sample_time=design.sample_time)\n"
            "controllers = fpcontrol.synthesize(design, plant)\n"
            "controllers"),
        new_code_cell("fpcontrol.plot.poles(plant, controllers)"),
        new_code_cell(
            "verdict = fpcontrol.verify_design(design, controllers=controllers, runs=8, bands=100)\n"
            "verdict"),
        new_code_cell(
            "from fpcontrol.verify.gate import format_table\n"
            "\n"
            "print(format_table(verdict))\n"
            "assert verdict.status == 'PASS'"),
        new_code_cell("fpcontrol.plot.time_history(verdict.nominal, design)"),
        new_code_cell("fpcontrol.plot.monte_carlo(verdict.monte_carlo, verdict.nominal)"),
        new_code_cell("fpcontrol.plot.loops(verdict.margins, channels=design.interface.input_names)"),
    ],
    "03_cubesat_docking.ipynb": [
        new_markdown_cell(
            "# A CubeSat docking across two superconducting pucks\n\n"
            "A 4 kg CubeSat with four magnets on its face, held over two pucks, on 0.5 N "
            "thrusters. We look at the configuration, the controllers' poles and the nominal "
            "verification of the LQI law (the report adds the MPC docking manoeuvre)."),
        new_code_cell(
            "import fpcontrol\n\n"
            "design = fpcontrol.load_design('../../designs/cubesat_docking.toml')\n"
            "fpcontrol.plot.configuration(design)"),
        new_code_cell(
            "plant = fpcontrol.linearize(design.interface, sample_time=design.sample_time)\n"
            "controllers = fpcontrol.synthesize(design, plant, nmpc=False)\n"
            "fpcontrol.plot.poles(plant, controllers)"),
        new_code_cell(
            "from fpcontrol.verify.gate import format_table\n"
            "\n"
            "verdict = fpcontrol.verify_design(design, controllers=controllers, runs=4, maneuver=False)\n"
            "print(format_table(verdict))"),
    ],
    "04_free_target.ipynb": [
        new_markdown_cell(
            "# A free target: two bodies and the relative plant\n\n"
            "In a docking the pucks belong to a second free body. The chaser of the CubeSat "
            "design against a free 12 kg target with four coils, in low Earth orbit: the "
            "relative plant's modes beside the fixed target's, and the target's recoil."),
        new_code_cell(
            "import fpcontrol\n\n"
            "design = fpcontrol.load_design('../../designs/cubesat_free_target.toml')\n"
            "design.model"),
        new_code_cell(
            "relative = fpcontrol.linearize(design, sample_time=design.sample_time)\n"
            "fixed = fpcontrol.linearize(design.interface)\n"
            "print('relative plant :', relative)\n"
            "for what, plant in (('relative', relative), ('fixed target', fixed)):\n"
            "    f = fpcontrol.modal_analysis(plant).distinct_frequencies_rad_s()\n"
            "    print(f'{what:>12} modes, rad/s:', f.round(3))"),
    ],
}

for name, cells in BOOKS.items():
    nb = new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                            "language": "python"}})
    nbformat.write(nb, HERE / name)
    print("wrote", HERE / name)
