import os

# As the `feh-jax` command runs (`_feh_jax_cli`): equinox's runtime checks give NaN instead of
# a host callback, so that the suite's programs can be cached and stored (feh_jax checks its
# values in Python). equinox reads the switch once, at its import: before any import of it.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

# As in diffrax's test suite: float64 for the whole session (feh_jax also enables it on import).
jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import feh_jax as fj  # noqa: E402
from feh_jax import _memory_maps  # noqa: E402

# One persistent compilation cache for every test worker (pytest-xdist), the notebooks'
# kernels and the CLI subprocesses (they inherit FEH_JAX_CACHE_DIR): a program compiled by
# one of them is loaded by the others. FEH_JAX_NO_CACHE=1 turns it off.
os.environ.setdefault("FEH_JAX_CACHE_DIR", str(fj.cache_dir()))
# The CLI stores traced programs by default, the library on request (README, compilation);
# a test worker is a long-lived process like a notebook kernel, so it keeps the library's
# default even where a test runs the CLI in-process. test_compile turns the store on for its
# own tests, and test_cli checks the CLI's default in a subprocess.
os.environ.setdefault("FEH_JAX_STORE_PROGRAMS", "0")
fj.enable_compilation_cache()


@pytest.fixture(autouse=True)
def _memory_map_guard():
    """After each test, release compiled programs if the worker holds more than half of the
    kernel's memory-map cap ([`feh_jax.guard_memory_maps`][]): a worker that held every
    program of the suite crashed in XLA past the cap (vm.max_map_count = 65,530)."""
    yield
    fj.guard_memory_maps()


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # an xdist worker: report to the controller
        session.config.workeroutput["memory_maps"] = dict(_memory_maps.STATS)


_WORKER_MAPS: list = []


def pytest_testnodedown(node, error):
    stats = getattr(node, "workeroutput", {}).get("memory_maps")
    if stats:
        _WORKER_MAPS.append((node.gateway.id, stats))


def pytest_terminal_summary(terminalreporter):
    rows = _WORKER_MAPS or [("main", dict(_memory_maps.STATS))]
    cap = _memory_maps.limit()
    per_worker = ", ".join(f"{w} peak {s['peak']}, {s['releases']} releases" for w, s in rows)
    terminalreporter.write_line(f"memory maps (cap {cap}): {per_worker}")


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


# The long proof cases, marked `slow` here (not in their files, so that the marking stays in
# one place): `.ci/run` runs them, `pytest -m "not slow"` leaves them out.
_SLOW = {
    "test_channels.py": {
        "test_voltage_only_calibrates_the_patch",
        "test_w_only_leaves_the_patch_unidentified",
        "test_w_and_v_separate_the_mechanics_and_the_patch",
        "test_load_sweep_finds_the_optimum_load",
        "test_diagnose_on_voltage_names_a_hidden_cubic_stiffness",
        "test_cli_diagnose_on_w_and_v_of_the_model_names_nothing",
    },
    "test_diagnose.py": "all but test_bad_input",
    "test_discover.py": {
        "test_user_candidate_composes_and_its_frequency_starts_from_the_line",
        "test_discovers_a_fixed_frequency_shake",
        "test_discovered_force_r2_fits_the_phase_per_record",
        "test_null_case_discovers_nothing",
        "test_in_library_case_discovers_nothing",
        "test_discovers_dry_friction_in_its_form",
    },
    "test_calibrate.py": {
        "test_noise_free_recovery_within_1_percent",
        "test_divergent_start_recovers_never_nan",
        "test_m_and_beta_correlated_on_one_record_separated_by_several",
        "test_table_correction_closes_a_lift_error",
    },
    "test_cli.py": {"test_diagnose_command", "test_cli_stores_programs_by_default"},
    "test_trust.py": {"test_out_of_library_line_is_not_explained"},
    "test_simulate.py": {"test_late_time_gradient_with_saveat_ts"},
    "test_sweep.py": {"test_sharded_sweep_is_identical_to_single_device"},
    "test_equivalent_beam.py": {"test_beam_width_inferred_from_table_A1"},
    "test_continuation_harvester.py": {"test_normal_form_start_and_multiplier_accuracy"},
    "test_continuation.py": {"test_parkinson_smith_stable_branches_match_transients"},
    "test_orbit.py": {"test_harvester_orbit_gradients_match_finite_differences"},
    "test_notebooks.py": {"test_notebook_runs"},
    "test_coverage.py": {
        "test_user_friction_sigma_covers_the_truth",
        "test_diagnose_reports_the_sigma_of_calibrate",
        "test_true_model_is_not_called_a_misfit",
    },
}


def _is_slow(item):
    names = _SLOW.get(item.path.name)
    if names is None:
        return False
    if isinstance(names, str):
        return item.originalname != "test_bad_input"
    return item.originalname in names


def pytest_collection_modifyitems(items):
    for it in items:
        if _is_slow(it):
            it.add_marker(pytest.mark.slow)
    items.sort(key=lambda it: 0 if it.path.name in _LONG else 1)


class CompileCount:
    """Counts XLA compilations by program name while active (a jax.monitoring listener)."""

    def __init__(self):
        self.names = []
        self.active = False

    def __call__(self, event, duration, **kw):
        if self.active and event == "/jax/core/compile/backend_compile_duration":
            self.names.append(kw.get("fun_name", "?"))

    def count(self, name=None):
        return sum(1 for n in self.names if name is None or name in n)


@pytest.fixture
def compiles():
    """`with compiles() as c: ...; c.count("_solve")`: compilations inside the block."""
    import contextlib

    from jax import monitoring

    counter = CompileCount()
    monitoring.register_event_duration_secs_listener(counter)

    @contextlib.contextmanager
    def block():
        counter.names.clear()
        counter.active = True
        try:
            yield counter
        finally:
            counter.active = False

    yield block
    counter.active = False
