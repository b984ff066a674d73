"""EAI 680 analog-computer emulator: parse a patch, compile it to arrays, run it, report.

The small public API (see README.md, "Python API"):

    import eai680
    patch = eai680.load("patches/copying_system.patch")
    run = eai680.run(patch, case="B-extension", set={"P_s": 1000})
    run.trace("e"), run.overloads
    sw = eai680.sweep(patch, case="appendix-c", vary={"P_s": "1000:2000:5"})
    sw.value("P_s"), sw.status, sw.peak("e")

The names are loaded on first use (PEP 562), so that ``import eai680.tools.cli`` (the
console script) costs nothing until its main() runs: a Ctrl-C while numpy loads is then
caught there like any other, and exits 130 without a traceback.
"""
from importlib import import_module

_EXPORTS = {
    "load": "emulator.api", "compile_patch": "emulator.api", "check": "emulator.api",
    "run": "emulator.api", "Run": "emulator.api", "sweep": "emulator.api", "Diagnostic": "errors",
    "PatchError": "errors", "PatchErrors": "errors", "RunFault": "errors",
    "UsageError": "errors",
}
__all__ = list(_EXPORTS)


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eai680")
    except PackageNotFoundError:   # a bare checkout on sys.path, not installed
        return "unknown"


def __getattr__(name):
    if name == "__version__":
        globals()[name] = _installed_version()
        return globals()[name]
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'eai680' has no attribute '{name}'")


def __dir__():
    return sorted(list(globals()) + __all__)
