"""Traced programs kept across processes: ``jax.export`` artifacts on disk.

JAX's persistent compilation cache (``planners.cli.enable_compilation_cache``) saves XLA's work on a
program, but every new process still *traces* the Python that builds it before the cache can even be
asked: for the planning loop (MJX kinematics, the GPIS, the clearance tasks, vmapped over the batch)
that is seconds per batch shape, most of a warm process's overhead (measured on the 2-core CPU,
Allegro x teacan, 16 rows: 3.75 s to trace and lower the loop, 0.13 s to deserialise and lower its
exported form). Here a program is traced once, exported (``jax.export``: its StableHLO module and the
shapes it takes), written to the program cache, and later processes deserialise it instead of
tracing; the compilation cache then skips XLA too. Results are those of the traced program (the
same module; bit-equal on the CPU, ``tests/test_program_cache.py``; on the GPU the exported module
compiles to other float rounding than a plain ``jit`` of the same function, as another batch size
does: measured on one H100, dora x teacan, 400 x 16 rows, 22 of 32 result arrays differed in bits,
feasible 98.75 vs 98.50 %; cold and warm cached processes gave the same bits).

Key of a program: its name; the pytree structure of its arguments, which holds every static option
(the config's ints, strings and on/off pattern; the hand model's static fields), hashed from its
pickle; every leaf's shape, dtype and weak type; the static values the function closes over; the
versions of jax, jaxlib, mujoco-mjx, mujoco, numpy and scipy; the
backend and device kind; the global flags a trace reads (:func:`trace_flags`); and a fingerprint of this
package's own files (every ``.py`` of ``gpis_jax``, ``hands`` and ``planners`` and the hand assets),
so that an edited or upgraded install never loads a stale program.

Files: ``<directory>/<name>-<key>.jaxexport`` (the output structure, pickled, then the serialised
export), written atomically and readable by others. The directory is off (None) unless set:
the ``gpis-grasp`` command sets it beside the compilation cache (``$XDG_CACHE_HOME/gpis-grasp/programs``,
``GPIS_GRASP_NO_CACHE=1`` turns both off; :func:`set_directory` in your own code). A file that cannot be
read is traced and written anew. Loading unpickles the output structure, so a folder that other users
can write to is not used (warned once). Files accumulate over upgrades and edits (each changes every
key): delete the folder to clear it. Only single-device programs go through here (a sharded loop
traces as before); functions from outside this package are keyed by their arguments, static values
and name only, so a caller of :func:`compile_program` must pass every value its function closes over
as ``static``.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import pickle
import struct
import warnings
import weakref
from pathlib import Path
from typing import Callable

import jax
import numpy as np
from jax import export as jax_export

from gpis_jax.files import write_all

_DIRECTORY: Path | None = None
_FINGERPRINT: str | None = None
_INSTANCES: "weakref.WeakSet" = weakref.WeakSet()  # every cached_jit, for clear_all
_PACKAGES = ("gpis_jax", "hands", "planners")
_SUFFIXES = (".py", ".xml", ".toml", ".stl", ".obj")


def set_directory(path: str | os.PathLike | None) -> Path | None:
    """Keep exported programs in ``path`` (created when first written); None turns the cache off."""
    global _DIRECTORY
    _DIRECTORY = None if path is None else Path(path)
    return _DIRECTORY


def directory() -> Path | None:
    """The program cache folder, or None (off)."""
    return _DIRECTORY


def source_fingerprint() -> str:
    """sha256 over the relative paths and bytes of this package's source and hand assets, computed once,
    when this module is imported (files edited later in a running process do not change it)."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        root = Path(__file__).resolve().parents[1]
        digest = hashlib.sha256()
        for package in _PACKAGES:
            for path in sorted((root / package).rglob("*")):
                if path.suffix in _SUFFIXES and path.is_file() and "__pycache__" not in path.parts:
                    digest.update(str(path.relative_to(root)).encode())
                    digest.update(path.read_bytes())
        _FINGERPRINT = digest.hexdigest()
    return _FINGERPRINT


def _versions() -> tuple:
    found = []
    for name in ("jax", "jaxlib", "mujoco-mjx", "mujoco", "numpy", "scipy"):
        try:
            found.append(importlib.metadata.version(name))
        except importlib.metadata.PackageNotFoundError:
            found.append(None)
    return tuple(found)


def trace_flags() -> tuple:
    """The global JAX settings a trace reads that are not arguments: x64, matmul precision, dtype and
    rank promotion, the PRNG."""
    config = jax.config
    return (bool(config.jax_enable_x64), str(config.jax_default_matmul_precision),
            str(config.jax_numpy_dtype_promotion), str(config.jax_numpy_rank_promotion),
            str(config.jax_default_prng_impl))


def _leaf_aval(leaf) -> tuple:
    """(shape, dtype, weak type) of an argument leaf: an array, a ``jax.ShapeDtypeStruct`` or a Python scalar."""
    weak = getattr(leaf, "weak_type", type(leaf) in (int, float, complex))  # numpy scalars and bools are strong
    return tuple(getattr(leaf, "shape", np.shape(leaf))), jax.numpy.result_type(leaf).name, bool(weak)


def program_key(name: str, args: tuple, static: tuple = ()) -> str:
    """The hex sha256 that names the program ``name`` traced for ``args`` and the hashable ``static``
    values bound into it (module docstring)."""
    leaves, in_tree = jax.tree_util.tree_flatten(args)
    device = jax.devices()[0]
    parts = (name, repr(static), pickle.dumps(in_tree), tuple(_leaf_aval(x) for x in leaves), _versions(),
             jax.default_backend(), device.device_kind, trace_flags(), source_fingerprint())
    return hashlib.sha256(repr(parts).encode()).hexdigest()


class Program:
    """A compiled program over pytrees: call it with arguments of the structure and shapes it was
    compiled for; ``traced`` tells whether this process traced it (False: loaded from the cache)."""

    def __init__(self, compiled, out_tree, traced: bool):
        self.compiled, self.out_tree, self.traced = compiled, out_tree, traced

    def __call__(self, *args):
        return jax.tree_util.tree_unflatten(self.out_tree, self.compiled(*jax.tree_util.tree_leaves(args)))

    def memory_analysis(self):
        return self.compiled.memory_analysis()


def _flat(function: Callable, in_tree, out_trees: list) -> Callable:
    def flat(*leaves):
        outputs, out_tree = jax.tree_util.tree_flatten(function(*jax.tree_util.tree_unflatten(in_tree, leaves)))
        out_trees.append(out_tree)
        return outputs

    return flat


def _write(path: Path, out_tree, blob: bytes) -> None:
    head = pickle.dumps(out_tree)
    write_all(path.parent, {path.name: struct.pack("<Q", len(head)) + head + blob})


def _read(path: Path):
    data = path.read_bytes()
    (length,) = struct.unpack("<Q", data[:8])
    return pickle.loads(data[8:8 + length]), jax_export.deserialize(bytearray(data[8 + length:]))


def _plain(flat, leaves, out_trees) -> Program:
    return Program(jax.jit(flat).lower(*leaves).compile(), out_trees[-1], True)


def _trusted(folder: Path) -> bool:
    """A folder others cannot write to (loading unpickles the output structure): not group- or
    world-writable, where it exists."""
    try:
        return not folder.exists() or not folder.stat().st_mode & 0o022
    except OSError:
        return False


_WARNED: set = set()


def _warn_once(name: str, message: str) -> None:
    if name not in _WARNED:
        _WARNED.add(name)
        warnings.warn(message, stacklevel=3)


def compile_program(name: str, function: Callable, args: tuple, static: tuple = ()) -> Program:
    """``function(*args)`` compiled for these arguments' structure and shapes, through the program
    cache when it is on (loaded if a process traced it before, else traced, exported and written).
    ``static``: every value ``function`` closes over that shapes the program (loop lengths, switches);
    they are part of the key, as the arguments' structure and shapes are. A program jax.export cannot
    take, or a cache folder others can write to, compiles plainly (warned once)."""
    leaves, in_tree = jax.tree_util.tree_flatten(args)
    out_trees: list = []
    flat = _flat(function, in_tree, out_trees)
    folder = _DIRECTORY
    if folder is None:
        return _plain(flat, leaves, out_trees)
    if not _trusted(folder):
        _warn_once("untrusted", f"program cache {folder} is writable by other users: not used (planners/program_cache.py)")
        return _plain(flat, leaves, out_trees)
    try:
        path = folder / f"{name}-{program_key(name, args, static)}.jaxexport"
    except (pickle.PicklingError, TypeError, AttributeError):  # structure that cannot be keyed: no cache
        return _plain(flat, leaves, out_trees)
    try:
        if path.is_file():
            out_tree, exported = _read(path)
            return Program(jax.jit(exported.call).lower(*leaves).compile(), out_tree, False)
    except Exception:  # noqa: BLE001 - unreadable, or from an incompatible writer: trace anew and rewrite
        pass
    try:
        exported = jax_export.export(jax.jit(flat))(*leaves)
    except Exception as error:  # noqa: BLE001 - e.g. a custom call jax.export does not allow
        _warn_once(name, f"program {name!r} cannot be exported ({type(error).__name__}: {error}); "
                         "it is traced in every process")
        return _plain(flat, leaves, out_trees)
    try:
        _write(path, out_trees[-1], exported.serialize())
    except (OSError, ImportError, pickle.PicklingError, TypeError):  # read-only cache, no flatbuffers: unsaved
        pass
    return Program(jax.jit(exported.call).lower(*leaves).compile(), out_trees[-1], True)


def abstract_signature(tree) -> tuple:
    """Hashable pytree structure + (shape, dtype, weak type) of every leaf: what a compiled function
    is specialised to (the in-process part of a program's key)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(_leaf_aval(x) for x in leaves)


def _abstract_key(args: tuple, static: tuple) -> tuple:
    return abstract_signature(args), static, trace_flags(), _DIRECTORY


class cached_jit:  # noqa: N801 - used like jax.jit
    """``jax.jit(function, static_argnums=...)`` whose compilations go through :func:`compile_program`
    (so through the program cache when it is on), kept per argument structure, shapes and static
    values; ``_cache_size()`` counts them, as a jitted function's does. Arguments are pytrees of
    arrays (and Python scalars) except those at ``static_argnums`` (hashable)."""

    def __init__(self, name: str, function: Callable, static_argnums: tuple = ()):
        self.name, self.function, self.static_argnums = name, function, tuple(sorted(set(static_argnums)))
        self._programs: dict = {}
        _INSTANCES.add(self)

    def _split(self, args: tuple):
        static = tuple(args[i] for i in self.static_argnums)
        dynamic = tuple(a for i, a in enumerate(args) if i not in self.static_argnums)
        return static, dynamic

    def _bound(self, static: tuple) -> Callable:
        def call(*dynamic):
            it, values = iter(dynamic), dict(zip(self.static_argnums, static))
            return self.function(*(values[i] if i in values else next(it) for i in range(len(dynamic) + len(static))))

        return call

    def __call__(self, *args, **kwargs):
        if kwargs:
            raise TypeError(f"{self.name}: pass arguments by position (got keywords {sorted(kwargs)})")
        if any(not 0 <= i < len(args) for i in self.static_argnums):
            raise TypeError(f"{self.name}: static_argnums {self.static_argnums} out of range for {len(args)} arguments")
        static, dynamic = self._split(args)
        key = _abstract_key(dynamic, static)
        program = self._programs.get(key)
        if program is None:
            program = self._programs[key] = compile_program(self.name, self._bound(static), dynamic, static)
        return program(*dynamic)

    def _cache_size(self) -> int:
        return len(self._programs)

    def clear(self) -> None:
        self._programs.clear()


source_fingerprint()  # at import: the code this process runs, not what the files hold later


def clear_all() -> None:
    """Drop the compiled programs every :class:`cached_jit` holds (their files stay on disk)."""
    for instance in list(_INSTANCES):
        instance.clear()
