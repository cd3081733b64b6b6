import jax

# As in diffrax's test suite: float64 for the whole session (feh_jax also enables it on import).
jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import feh_jax as fj  # noqa: E402


@pytest.fixture(scope="session")
def model():
    return fj.default_model()


@pytest.fixture(scope="session")
def table():
    return fj.default_table()


@pytest.fixture(scope="session")
def zero_table(table):
    return fj.ForceTable(table.U, table.alpha, 0 * table.F_D, 0 * table.F_L)


# The longest tests first: with work stealing (`-n 2 --dist worksteal`) no worker is left
# alone with a long test at the end of the run.
_LONG = ("test_notebooks.py", "test_diagnose.py")


def pytest_collection_modifyitems(items):
    items.sort(key=lambda it: 0 if it.path.name in _LONG else 1)
