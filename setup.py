"""The wheel carries the shipped files (models, example missions and configuration, scenarios) as
package data under companion/_assets/, in the repository's layout (see companion/assets.py).
Everything else is in pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
# (folder in the repository, file patterns): copied to companion/_assets/<folder>
ASSETS = (
    ("models", ("**/*.onnx", "**/*.json", "**/*.txt", "**/*.md", "**/LICENSE*")),
    ("missions", ("*.yaml",)),
    ("config", ("*.yaml", "*.service")),
    ("sitl/scenarios", ("*.yaml",)),
)


class BuildWithAssets(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads the checkout's own folders
        target = Path(self.build_lib) / "companion" / "_assets"
        for folder, patterns in ASSETS:
            for pattern in patterns:
                for src in sorted((HERE / folder).glob(pattern)):
                    if src.is_file():
                        dst = target / folder / src.relative_to(HERE / folder)
                        dst.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(src, dst)


setup(cmdclass={"build_py": BuildWithAssets})
