"""Test setup: float64 on for the derivative checks (float32 paths cast explicitly)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("GPIS_GRASP_NO_CACHE", "1")  # CLI tests leave no compile cache in the user's home

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


import pytest  # noqa: E402

_COMPILES: list = []  # one entry per XLA backend compilation in this test process
jax.monitoring.register_event_duration_secs_listener(
    lambda name, seconds, **_: _COMPILES.append(seconds) if name == "/jax/core/compile/backend_compile_duration" else None)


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
