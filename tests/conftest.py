"""Test setup: float64 on for the derivative checks (float32 paths cast explicitly); one JAX
persistent compilation cache shared by the run's worker processes (a fresh temporary directory per
run, removed at its end), so a program that several test files compile is compiled once."""

import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("GPIS_GRASP_NO_CACHE", "1")  # CLI tests leave no compile cache in the user's home

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


import pytest  # noqa: E402

_COMPILES: list = []  # one entry per XLA program compiled or loaded from the shared cache in this test process
jax.monitoring.register_event_duration_secs_listener(
    lambda name, seconds, **_: _COMPILES.append(seconds) if name == "/jax/core/compile/backend_compile_duration" else None)
# a program served by the persistent cache counts too: "no recompile" means no new program at all,
# not one that another test happened to compile first
jax.monitoring.register_event_listener(
    lambda name, **_: _COMPILES.append(0.0) if name == "/jax/compilation_cache/cache_hits" else None)

_SHARED_CACHE = "GPIS_GRASP_TEST_XLA_CACHE"  # set by the controlling process, read by its workers


def pytest_configure(config):
    """The controlling process (or the only one, with ``-n 0``) makes the run's cache directory; the
    workers it starts inherit its path through the environment. Every process points JAX at it."""
    if not hasattr(config, "workerinput") and _SHARED_CACHE not in os.environ:
        os.environ[_SHARED_CACHE] = config._gpis_grasp_xla_cache = tempfile.mkdtemp(prefix="gpis-grasp-tests-xla-")
    from planners.cli import use_compilation_cache

    use_compilation_cache(os.environ[_SHARED_CACHE])


def pytest_unconfigure(config):
    path = getattr(config, "_gpis_grasp_xla_cache", None)
    if path:
        shutil.rmtree(path, ignore_errors=True)
        os.environ.pop(_SHARED_CACHE, None)


def _compiles_during(function, *args, **kwargs):
    """``(output, number of XLA compilations while running it)``."""
    before = len(_COMPILES)
    output = jax.block_until_ready(function(*args, **kwargs))
    return output, len(_COMPILES) - before


@pytest.fixture
def compiles_during():
    """``compiles_during(function, *args, **kwargs) -> (output, XLA compilations while it ran)``."""
    return _compiles_during


def _memory_maps() -> int:
    """Memory mappings of this process (Linux; 0 elsewhere): each compiled XLA CPU program holds some."""
    try:
        with open("/proc/self/maps") as maps:
            return sum(1 for _ in maps)
    except OSError:
        return 0


_PEAK_MAPS = [0]


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Free every compiled program after each test module (JAX's caches and the planner's loop cache).
    Full-suite runs crashed inside XLA's CPU compiler late in the suite (SIGSEGV/SIGABRT in
    ``backend_compile``, a different test each run, every module passing alone). One process compiles
    over a thousand programs and each holds memory mappings (the kernel allows ``vm.max_map_count`` per
    process), so this keeps mappings and memory bounded; the suspected cause, not a proven one. The peak
    mapping count is printed at the end of the run."""
    yield
    _PEAK_MAPS[0] = max(_PEAK_MAPS[0], _memory_maps())
    from planners.planner import clear_compiled

    clear_compiled()


def pytest_collection_modifyitems(items):
    """Files holding a ``slow`` test first (stable otherwise): with ``--dist loadfile`` the workers take
    files in this order, so the long ones start early instead of ending the run alone."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)


def pytest_terminal_summary(terminalreporter):
    if not _PEAK_MAPS[0]:  # the controller of parallel workers ran no test itself
        return
    terminalreporter.write_line(f"peak memory mappings of the test process (before each module's release): "
                                f"{_PEAK_MAPS[0]} (limit: vm.max_map_count)")
