"""The package's numba cache is keyed by all its compiled modules (stap_drake.numerics.jit).

numba's own cache keys a function by its defining file only: a caller cached
before its callee (in another module) changed keeps running the old callee.
The two processes below show that with plain ``numba.njit(cache=True)``, and
show that ``stap_drake.numerics.jit.njit(cache=True)`` recompiles instead.
"""

import subprocess
import sys
import textwrap

import pytest

CALLEE = "from numba import njit\n\n@njit(cache=True)\ndef g(x):\n    return x + {value}\n"

CALLER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {folder!r})
    {imports}
    from callee import g

    @njit(cache=True{extra})
    def f(x):
        return g(x)

    print(f(1.0), sum(f.stats.cache_hits.values()))
    """
)


def _run(folder, value: int, package_cache: bool) -> tuple[float, int]:
    """Writes the callee with ``value``, runs the caller in a fresh process."""
    (folder / "callee.py").write_text(CALLEE.format(value=value))
    if package_cache:
        # The digest over the callee's file, as stap_drake.numerics.jit keys the package's.
        imports = (
            "from stap_drake.numerics.jit import njit, sources_digest\n"
            f"DIGEST = sources_digest([{str(folder / 'callee.py')!r}])"
        )
        extra = ", digest=DIGEST"
    else:
        imports, extra = "from numba import njit", ""
    (folder / "caller.py").write_text(
        CALLER.format(folder=str(folder), imports=imports, extra=extra)
    )
    out = subprocess.run(
        [sys.executable, str(folder / "caller.py")], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    result, hits = out.stdout.split()
    return float(result), int(hits)


@pytest.mark.parametrize("package_cache", [False, True], ids=["numba_cache", "package_cache"])
def test_a_change_in_another_module_recompiles_the_caller(tmp_path, package_cache):
    first, _ = _run(tmp_path, 1, package_cache)
    assert first == 2.0
    again, hits = _run(tmp_path, 1, package_cache)
    assert again == 2.0 and hits == 1  # unchanged sources: the cache is used
    changed, _ = _run(tmp_path, 10, package_cache)
    if package_cache:
        assert changed == 11.0  # recompiled with the new callee
    else:
        # numba's own cache: the caller's file did not change, the stale code runs.
        assert changed == 2.0


def test_the_package_digest_covers_the_modules_whose_constants_are_compiled_in():
    """The period's core compiles params' flag indices and laws' margins into its code, and
    planner/period.py the attitude-branch constants of task/branches.py: those files key the
    cache too (found by following the imports, not by a list)."""
    from stap_drake.numerics import jit

    files = {
        str(p.relative_to(jit._PACKAGE))
        for p in jit.import_closure(jit._PACKAGE / n for n in jit.COMPILED_MODULES)
    }
    assert {
        "numerics/core.py",
        "numerics/escape.py",
        "planner/period.py",
        "numerics/params.py",
        "numerics/laws.py",
        "task/branches.py",
    } <= files
    assert {"numerics/core.py", "numerics/qp.py", "task/chain.py"} <= set(jit.COMPILED_MODULES)
    # Modules nothing compiled imports stay out (a CLI change recompiles nothing).
    assert not {"cli/__init__.py", "simulate.py", "planner/system.py"} & files
