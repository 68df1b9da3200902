"""The bundled suites, installed as the package ``harness.suites``.

pyproject.toml maps ``harness.suites`` to this folder and ships its YAML files as package data,
so an installed raybench finds ``raybench run quick`` without a checkout while this folder stays
the one copy of each suite. This file makes it a regular package: setuptools' editable installs
cannot map a namespace sub-package of ``harness`` to a folder outside it.
"""
