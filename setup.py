"""Packaging beyond pyproject.toml: which files a wheel holds.

The Hydra configs stay in the top-level ``conf/`` folder of the checkout and install as the
``primal2.conf`` package (``python -m primal2`` finds them through ``pkg://primal2.conf``); the
shipped models and moving.ai maps are package data. pyproject.toml cannot map a folder outside
``primal2/`` into it while discovering the subpackages, hence this file.
"""

from setuptools import find_namespace_packages, find_packages, setup

CONF = ["primal2.conf", *(f"primal2.conf.{p}" for p in find_namespace_packages("conf"))]

setup(
    packages=[*find_packages(include=["primal2", "primal2.*"]), *CONF],
    package_dir={"primal2.conf": "conf"},
    package_data={
        "primal2.models": ["*.pt", "*.md"],
        "primal2.maps": ["*.map", "*.scen", "*.md"],
        **{p: ["*.yaml"] for p in CONF},
    },
)
