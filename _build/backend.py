"""The build backend: setuptools', asking for mypy (mypyc) only where the compiled build
is asked for (``GER_ABM_COMPILE=1``, see setup.py), so that a pure install downloads no
compiler."""

from __future__ import annotations

import os

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403  (the rest of the backend, as setuptools')

#: the mypy whose mypyc the compiled build is made and tested with
MYPYC = "mypy==2.4.1"


def _compiler() -> list[str]:
    return [MYPYC] if os.environ.get("GER_ABM_COMPILE", "") not in ("", "0") else []


def get_requires_for_build_wheel(config_settings=None):  # type: ignore[no-untyped-def]
    return _setuptools.get_requires_for_build_wheel(config_settings) + _compiler()


def get_requires_for_build_editable(config_settings=None):  # type: ignore[no-untyped-def]
    return _setuptools.get_requires_for_build_editable(config_settings) + _compiler()
