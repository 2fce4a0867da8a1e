"""Installs the top-level folders pipeline/, server/ and web/ as lidarbench.pipeline, lidarbench.server and
lidarbench.web, so a wheel adds no top-level package but `lidarbench` (PyPI has a `pipeline`, web.py a `web`).
The folder list is computed here because pyproject.toml cannot map folders and find their subpackages at once."""

from setuptools import find_packages, setup

MAPPED = {"lidarbench.pipeline": "pipeline", "lidarbench.server": "server", "lidarbench.web": "web"}


def _packages() -> list[str]:
    names = ["lidarbench", *(f"lidarbench.{p}" for p in find_packages("lidarbench"))]
    for package, folder in MAPPED.items():
        names += [package, *(f"{package}.{p}" for p in find_packages(folder))]
    return names


setup(packages=_packages(), package_dir={"lidarbench": "lidarbench", **MAPPED})
