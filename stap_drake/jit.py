"""numba's ``njit`` with an on-disk cache that knows every compiled module of the package.

numba keys a cached function by the source of the file that defines it, and
nothing else. The compiled functions here call each other across modules:
:func:`stap_drake.planner.period.period_step` calls the kernel (:mod:`stap_drake.kernel`)
and the serial chain (:mod:`stap_drake.task.chain`), and numba compiles the
callees into the caller. A change to ``kernel.py`` alone therefore left the
cached ``period_step`` running the old kernel (measured: an escape
change had no effect until ``period.py`` itself changed). The planner then
disagrees with its own numpy reference, silently, on any checkout whose cache
was written before the change (an editable install that was pulled, a notebook
kernel, a developer's tree; a fresh CI clone has no cache and never shows it).

:func:`njit` here is ``numba.njit`` whose ``cache=True`` keys every cached
function by its own file as numba does **and** by a digest of the package's
compiled modules (:data:`COMPILED_MODULES`) and every package module they
import (:func:`import_closure`: numba also compiles the module-level values
it reads into the code): any change to any of them recompiles everything once
(~40 s), and a cache is never used with sources it was not built from.
``tests/test_jit.py`` shows numba's plain cache going stale across modules and
this one not.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numba
from numba.core import caching

_PACKAGE = Path(__file__).resolve().parent

#: The modules (relative to the package) that define compiled functions; the
#: cache is keyed by them and by every package module they import.
COMPILED_MODULES = (
    "jit.py",
    "kernel.py",
    "planner/period.py",
    "avoidance/spheres.py",
    "task/chain.py",
    "task/rotation.py",
    "task/branches.py",
    "task/wrap.py",
)


def sources_digest(paths) -> str:
    """SHA-256 over the names and contents of ``paths`` (files), in order."""
    h = hashlib.sha256()
    for path in paths:
        path = Path(path)
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _package_file(module: str) -> Path | None:
    """The file of ``stap_drake.a.b`` in this package (module or package), or None."""
    parts = module.split(".")
    if parts[0] != "stap_drake":
        return None
    base = _PACKAGE.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


#: ``from stap_drake.x import a, b`` (names possibly in parentheses over several
#: lines) or ``import stap_drake.x``, at any indentation.
_IMPORT = re.compile(
    r"^[ \t]*(?:from[ \t]+(?P<module>stap_drake[\w.]*)[ \t]+import[ \t]+"
    r"(?P<names>\([^)]*\)|[^\n#]+)|import[ \t]+(?P<plain>stap_drake[\w.]*))",
    re.MULTILINE,
)


def import_closure(roots) -> list[Path]:
    """``roots`` and every package module they import, directly or not (sorted).

    numba compiles a module-level value a compiled function reads (a flag, a
    gain index, a margin) into the machine code, so the cache must change when
    any module such a value comes from changes: ``kernel.py`` reads
    :mod:`stap_drake.core` and :mod:`stap_drake.laws`, ``period.py`` reads
    :mod:`stap_drake.task.spatial`. Following the imports (``from stap_drake.x
    import ...``, ``from stap_drake import x``, ``import stap_drake.x``, at any
    indentation) finds them without a list to keep up to date.
    """
    seen: set[Path] = set()
    todo = [Path(r) for r in roots]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for match in _IMPORT.finditer(path.read_text()):
            module, names, plain = match.group("module"), match.group("names"), match.group("plain")
            modules = [plain] if plain else [module]
            if names:
                modules += [
                    f"{module}.{n.split()[0]}" for n in names.strip("()").split(",") if n.strip()
                ]
            for name in modules:
                found = _package_file(name)
                if found is not None and found not in seen:
                    todo.append(found)
    return sorted(seen)


#: The digest every cached function of the package is keyed by.
PACKAGE_DIGEST = sources_digest(import_closure(_PACKAGE / name for name in COMPILED_MODULES))


def _stamped_cache_class(digest: str):
    """A numba ``FunctionCache`` whose source stamp also holds ``digest``."""

    class _Stamped:
        def get_source_stamp(self):
            return (super().get_source_stamp(), digest)

    locators = [
        type(f"Stamped{cls.__name__}", (_Stamped, cls), {})
        for cls in caching.CompileResultCacheImpl._locator_classes
    ]
    impl = type("StampedCacheImpl", (caching.CompileResultCacheImpl,), {})
    impl._locator_classes = locators
    return type("StampedFunctionCache", (caching.FunctionCache,), {"_impl_class": impl})


_PACKAGE_CACHE = _stamped_cache_class(PACKAGE_DIGEST)


def njit(*args, cache: bool = False, digest: str | None = None, **kwargs):
    """``numba.njit``, used as ``@njit`` or ``@njit(cache=True, ...)``.

    Args:
        cache: cache the compiled code on disk, keyed by the function's file
            and by ``digest``.
        digest: the digest the cache is keyed by (default
            :data:`PACKAGE_DIGEST`; tests pass their own).
        **kwargs: the other options of ``numba.njit``.
    """
    cache_class = _PACKAGE_CACHE if digest is None else _stamped_cache_class(digest)
    bare = len(args) == 1 and callable(args[0])  # @njit without parentheses
    signatures = () if bare else args

    def decorate(fn):
        dispatcher = numba.njit(*signatures, **kwargs)(fn)
        if cache:
            # What numba's own cache=True does (Dispatcher.enable_caching), with the
            # stamped cache class.
            dispatcher._cache = cache_class(dispatcher.py_func)
        return dispatcher

    return decorate(args[0]) if bare else decorate
