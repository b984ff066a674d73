"""EAI 680 analog-computer emulator: parse a patch, compile it to arrays, run it, report.

The small public API (see README.md, "Python API"):

    import eai680
    patch = eai680.load("patches/copying_system.patch")
    run = eai680.run(patch, case="B-extension", set={"P_s": 1000})
    run.trace("e"), run.overloads
"""
from .errors import Diagnostic, PatchError, PatchErrors, RunFault, UsageError
from .emulator.api import load, compile_patch, run, Run

__all__ = ["load", "compile_patch", "run", "Run", "Diagnostic", "PatchError",
           "PatchErrors", "RunFault", "UsageError"]
