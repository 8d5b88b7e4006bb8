"""Build hook: ship the design files of ``designs/`` inside the wheel as ``fpcontrol/designs/``.

``designs/*.toml`` in the project root is the one copy of the shipped designs: the README,
the Makefile and the tests name those paths. Installed from a wheel or an sdist, fpcontrol
finds them as package data in ``fpcontrol/designs/``; this ``build_py`` copies them there
in the build tree, so no second copy is kept by hand and no symlink enters the wheel.
Editable installs skip the copy: fpcontrol then reads the checkout's ``designs/``
(see :mod:`fpcontrol.commands.init`). ``MANIFEST.in`` puts this file and ``designs/*.toml``
into the sdist, so a wheel built from the sdist has them too.
"""

from __future__ import annotations

from pathlib import Path

from setuptools.command.build_py import build_py

SOURCE = Path(__file__).resolve().parent / "designs"
PACKAGE_DIR = ("fpcontrol", "designs")


class BuildPyWithDesigns(build_py):
    """``build_py`` that also copies ``designs/*.toml`` into ``fpcontrol/designs/``."""

    def _design_files(self) -> list[tuple[Path, Path]]:
        target = Path(self.build_lib, *PACKAGE_DIR)
        return [(src, target / src.name) for src in sorted(SOURCE.glob("*.toml"))]

    def run(self) -> None:
        super().run()
        if self.editable_mode:  # the checkout's designs/ is read directly
            return
        files = self._design_files()
        if not files:
            raise RuntimeError(f"no design files in {SOURCE}: the wheel would ship none")
        self.mkpath(str(files[0][1].parent))
        for src, dst in files:
            self.copy_file(str(src), str(dst))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if not self.editable_mode:
            outputs += [str(dst) for _, dst in self._design_files()]
        return outputs
