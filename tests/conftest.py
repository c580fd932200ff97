"""Shared fixtures: paper-size MMPC instances built from seeded generators."""

from __future__ import annotations

import numpy as np
import pytest

from ger_abm.control import MmpcProblem

TABLE3 = dict(alpha=[0.2, 0.05], p_rn=[160.0, 160.0], e_min=10.0, e_max=40.0, p_bn=80.0)


def random_master(seed: int, t: int = 24, **changes: object) -> MmpcProblem:
    """A master GER with Table 3 ratings and random profiles (the benchmark's instances)."""
    rng = np.random.default_rng(seed)
    kwargs: dict[str, object] = dict(
        p_ref=np.vstack([rng.uniform(-100, 120, t), rng.uniform(-100, 120, t)]),
        p_u_var=rng.normal(0.0, 40.0, t),
        e_init=float(rng.uniform(12, 38)),
        **TABLE3,
    )
    kwargs.update(changes)
    return MmpcProblem(**kwargs)  # type: ignore[arg-type]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """On the compiled build (``GER_ABM_COMPILE=1``, ger_abm/_native.py) a test marked
    ``spies`` is skipped: it replaces a method of a compiled class on an object to watch
    it, which compiled callers do not see (they call the method itself).  The sources'
    suite runs it; ``tests/scenarios/test_native_build.py`` holds the build to them."""
    import ger_abm.engine  # noqa: F401  (the engine's modules, as built)
    from ger_abm import _native

    if not _native.loaded():
        return
    skip = pytest.mark.skip(reason="replaces a method of a class the compiled build compiles")
    for item in items:
        if item.get_closest_marker("spies") is not None:
            item.add_marker(skip)


@pytest.fixture
def table3() -> dict[str, object]:
    return dict(TABLE3)
