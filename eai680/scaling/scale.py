"""Scale a problem file: the plan, the patch text and the derivation, in one call."""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import UsageError
from .algebra import Expander
from .derive import derivation
from .emit import Emitted, Emitter, patch_text
from .mechanize import Plan, build_plan
from .problem import Problem, read_problem


@dataclass
class Scaled:
    problem: Problem
    plan: Plan
    emitted: Emitted
    patch: str                     # the patch file's text

    def derivation(self, case: str | None = None, fmt: str = "text") -> str:
        if case is None:
            case = self.plan.nominal
        elif case not in self.problem.cases:
            raise UsageError(f"{self.problem.path}: no case '{case}' (cases: "
                             f"{', '.join(self.problem.cases) or 'none'})")
        return derivation(self.plan, self.emitted, case, fmt)

    @property
    def impossible(self) -> list:
        """Pots whose setting exceeds 1 in some case: the patch could not be set up."""
        return [p for p in self.plan.all_pots() if p.top > 1.0]


def scale_file(path: str) -> Scaled:
    """Parse, plan and emit; raises PatchErrors (file:line:col) or UsageError."""
    problem = read_problem(path)
    plan = build_plan(problem)
    em = Emitter(plan).emit()
    ex = Expander({a.name for a in problem.parameters} | set(problem.scales()) | {"B_s"},
                  set(problem.variables))
    note = "given" if plan.bs_given else "suggested from the fastest rate"
    text = patch_text(plan, em, ex, path, note)
    return Scaled(problem, plan, em, text)
