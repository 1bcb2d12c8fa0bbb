"""Package layout (everything else is in pyproject.toml).

``plugins/`` and ``scenes/`` stay at the top of the repository, where the design card puts
them, but install under vhr's namespace as ``vhr.plugins`` and ``vhr.scenes``: setuptools'
``package-dir`` maps them, and ``packages.find`` in pyproject.toml cannot list mapped
packages beside found ones, hence this file.
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["vhr", "vhr.*"]) + ["vhr.plugins", "vhr.scenes"],
    package_dir={"vhr.plugins": "plugins", "vhr.scenes": "scenes"},
)
