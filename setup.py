"""Package discovery: ``fgraph`` as it is, and the repository's ``models/`` folder installed under
the
import name ``fgraph_models`` (metadata lives in pyproject.toml)."""

from setuptools import find_packages, setup

models = find_packages(include=["models", "models.*"])
setup(
    packages=find_packages(include=["fgraph", "fgraph.*"])
    + ["fgraph_models" + name[len("models"):] for name in models],
    package_dir={"fgraph_models": "models"},
)
