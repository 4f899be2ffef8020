"""Ships ``impenv-gym.pth`` into site-packages (see ``_impenv_gym.py``); all metadata is in
pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.editable_wheel import editable_wheel

PTH = "impenv-gym.pth"


class BuildWithPth(build_py):
    """Regular wheels: copy the .pth next to the packages (site-packages root)."""

    def run(self):
        super().run()
        self.copy_file(PTH, str(Path(self.build_lib) / PTH), preserve_mode=False)

    def get_outputs(self, include_bytecode=1):
        return [*super().get_outputs(include_bytecode), str(Path(self.build_lib) / PTH)]


class EditableWithPth(editable_wheel):
    """Editable installs: add the .pth to the editable wheel as well."""

    def _install_namespaces(self, installation_dir, pth_prefix):
        super()._install_namespaces(installation_dir, pth_prefix)
        shutil.copy(PTH, Path(installation_dir) / PTH)


setup(cmdclass={"build_py": BuildWithPth, "editable_wheel": EditableWithPth})
