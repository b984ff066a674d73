"""The machine settings: each one described once, in SETTINGS.

A row says everything about a setting: its name, default, the range that keeps the
emulator's arithmetic finite, its unit, whether the fact is known of the EAI 680 or
assumed, and the sentence the docs show. The parser (which names exist), the resolver
(defaults and ranges), ``eai680 set`` (what may be edited) and the machine table of
docs/PATCH_FORMAT.md (``markdown_table``, checked by a test) all read this table.

Adding a setting is one row here; the table in docs/PATCH_FORMAT.md is then regenerated
with ``python -m eai680.emulator.settings`` (the test says so when it is stale).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: How a setting's value is written: a number (an expression), a comma list of
#: numbers (``gains``), or a case name (``default_case``).
NUMBER, NUMBER_LIST, CASE_NAME = "number", "list", "case"


@dataclass(frozen=True)
class Setting:
    """One [machine] setting.

    ``rule`` is the basic test and its wording: ``positive`` (> 0), ``off_or_positive``
    (>= 0, where 0 means ``zero``), ``fraction`` (between 0 and 1), ``flag`` (0 or 1),
    ``whole`` (a whole number >= 1). ``lo`` / ``hi`` bound a non-zero value further, so
    that no product or quotient the emulator forms with it leaves the float range.
    """

    name: str
    default: object
    doc: str
    unit: str = ""
    status: str = "known"          # "known" / "assumed" fact of the 680 (docs/EAI680.md),
    #                                or "emulator": a choice of the emulator, no hardware fact
    rule: str = "positive"
    lo: float | None = None
    hi: float | None = None
    zero: str = ""                 # what 0 means, for off_or_positive
    form: str = NUMBER
    per_case: bool = True          # may a [case] or --set change it
    shown_default: str = ""        # the default as the docs write it, when not a number

    def problem(self, v: float) -> str | None:
        """None if ``v`` is allowed, else what is expected ('must be > 0')."""
        zero = f" (0 = {self.zero})" if self.zero else ""
        if not math.isfinite(v):
            return "must be a finite number"
        if self.rule == "positive" and not v > 0:
            return "must be > 0"
        if self.rule == "off_or_positive" and not v >= 0:
            return f"must be >= 0{zero}"
        if self.rule == "fraction" and not 0 < v < 1:
            return "must be between 0 and 1"
        if self.rule == "fraction0" and not 0 <= v < 1:
            return f"must be >= 0 and < 1{zero}"
        if self.rule == "flag" and v not in (0, 1):
            return "must be 0 or 1"
        if self.rule == "whole" and not (v >= 1 and v == int(v)):
            return "must be a whole number >= 1"
        if v == 0:
            return None
        if self.lo is not None and abs(v) < self.lo:
            return f"must be at least {self.lo:g}{zero}"
        if self.hi is not None and abs(v) > self.hi:
            return f"must be at most {self.hi:g}"
        return None

    @property
    def range_text(self) -> str:
        """The allowed values, as the docs write them ('1e-06 to 1e+06')."""
        if self.form == CASE_NAME:
            return "a case of the patch"
        if self.rule == "flag":
            return "0 or 1"
        lo = f"{self.lo:g}" if self.lo is not None else {
            "positive": "above 0", "fraction": "above 0", "whole": "1"}.get(self.rule, "0")
        if self.rule.startswith("fraction"):
            span = f"{lo} to under 1"
        elif self.hi is None:
            span = f"{lo} or more"
        else:
            span = f"{lo} to {self.hi:g}"
        if self.rule == "whole":
            span = f"a whole number {span}"
        if self.form == NUMBER_LIST:
            span = f"numbers {span}"
        if self.zero:
            span = f"0 ({self.zero}) or {span}"
        return span

    @property
    def default_text(self) -> str:
        if self.shown_default:
            return self.shown_default
        return f"{self.default:g}"


SETTINGS = (
    Setting("time_scale", 1.0, "B_s: computer time T = time_scale * problem time t",
            rule="positive", lo=1e-6, hi=1e6),
    Setting("until", 1.0, "run length", unit="problem s", lo=1e-9, hi=1e9, status="emulator"),
    Setting("sample", 0.001, "interval between trace rows", unit="problem s", lo=1e-12,
            hi=1e9, status="emulator"),
    Setting("overload", 1.0, "overload threshold: an amplifier whose output magnitude "
            "exceeds it is overloaded (the console's overload lamp)", unit="MU", lo=1e-6,
            hi=1e3),
    Setting("clip", 0.0, "amplifier saturation level, 0 = off (e.g. 1.1 to model "
            "saturation)", unit="MU", status="assumed", rule="off_or_positive", zero="off",
            lo=1e-6, hi=1e3, shown_default="0 (off)"),
    Setting("halt", 0.0, "1 = drop to HOLD at the first overload (the run stops there)",
            rule="flag"),
    Setting("reference_volts", 100.0, "volts per machine unit, display only (a 100 V "
            "machine)", unit="V", status="assumed", lo=1e-3, hi=1e6),
    Setting("pot_resolution", 0.0, "round every pot setting to this step, 0 = exact "
            "(0.0001 models the 4-decimal dials)", status="assumed", rule="fraction0",
            zero="exact", lo=1e-9, shown_default="0 (exact)"),
    Setting("gains", (1.0, 10.0), "the input gains an amplifier offers, a comma list "
            "(every input gain of the patch must be one of them)", status="assumed",
            lo=1e-3, hi=1e3, form=NUMBER_LIST, per_case=False, shown_default="1, 10"),
    Setting("inputs_per_gain", 4.0, "how many inputs of each gain an amplifier offers",
            status="assumed", rule="whole", hi=100),
    Setting("rtol", 1e-8, "solver relative tolerance", rule="fraction", lo=1e-14, status="emulator"),
    Setting("atol", 1e-10, "solver absolute tolerance", unit="MU", lo=1e-15, hi=1.0, status="emulator"),
    Setting("max_step", 0.0, "largest solver step, 0 = ten sample intervals",
            unit="computer s", rule="off_or_positive", zero="ten sample intervals",
            lo=1e-12, hi=1e15, status="emulator"),
    Setting("sqrt_negative", 0.0, "square-root input below 0: 0 = fault (the circuit "
            "latches up), 1 = output 0 (division forms are always checked)", rule="flag", status="emulator"),
    Setting("hysteresis", 0.0, "hysteresis of comparators written without hyst=",
            unit="MU", rule="off_or_positive", hi=10.0, status="assumed"),
    Setting("overload_tol", 1e-6, "an excursion past overload counts only when its peak "
            "exceeds overload * (1 + overload_tol), so a variable scaled to exactly 1 MU is "
            "not overloaded by rounding (its time still starts at the threshold); above the "
            "solver's error at its default tolerance, far below what a lamp resolves",
            rule="off_or_positive", zero="the bare threshold", lo=1e-15, hi=0.1,
            status="emulator"),
    Setting("switch_time", 1e-6, "a comparator's switching time: how often a chattering "
            "comparator is reported to switch, and its ripple (the run follows the average)",
            unit="computer s", lo=1e-12, hi=1.0, status="assumed"),
    Setting("max_steps", 1e6, "run budget: solver steps (accepted, rejected and located "
            "events); a run that needs more stops with a fault that says why", rule="whole",
            hi=1e12, status="emulator"),
    Setting("max_wall", 600.0, "run budget: wall-clock seconds, 0 = no limit",
            unit="s", rule="off_or_positive", zero="no limit", lo=1e-6, hi=1e9,
            status="emulator"),
    Setting("default_case", None, "the case run when none is named: a case name, not an "
            "expression", form=CASE_NAME, per_case=False, shown_default="none", status="emulator"),
)

BY_NAME = {s.name: s for s in SETTINGS}
#: name -> the number a patch gets when it does not write the setting
DEFAULTS = {s.name: s.default for s in SETTINGS if s.form == NUMBER}


def setting(name: str) -> Setting | None:
    """The Setting called ``name``, or None if there is no such machine setting."""
    return BY_NAME.get(name)


def names() -> str:
    """Every setting's name, comma-separated, for error messages."""
    return ", ".join(BY_NAME)


def markdown_table(status: str | None = None) -> str:
    """The machine-settings table of the docs, generated from SETTINGS (``status``: only
    the settings of that status, e.g. "assumed" for the README)."""
    out = ["| key | meaning | default | unit | allowed | status |",
           "|---|---|---|---|---|---|"]
    for s in SETTINGS:
        if status is None or s.status == status:
            out.append(f"| `{s.name}` | {s.doc} | {s.default_text} | {s.unit or '-'} | "
                       f"{s.range_text} | {s.status} |")
    return "\n".join(out) + "\n"


#: Where the docs carry a generated table: (file from the repository root, status filter).
#: The table sits between the two marker lines; tests/test_settings.py compares it.
DOC_TABLES = (("docs/PATCH_FORMAT.md", None), ("README.md", "assumed"))
BEGIN = "<!-- machine settings: generated from eai680/emulator/settings.py -->"
END = "<!-- end of machine settings -->"


def doc_table(text: str) -> str | None:
    """The generated table inside ``text`` (between BEGIN and END), or None."""
    if BEGIN not in text or END not in text:
        return None
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") + "\n"


def write_docs(root: str) -> list:
    """Regenerate every doc table under ``root``; return the files changed."""
    import os

    changed = []
    for rel, status in DOC_TABLES:
        path = os.path.join(root, rel)
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        new = f"{head}{BEGIN}\n{markdown_table(status)}{END}{tail}"
        if new != text:
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(new)
            changed.append(rel)
    return changed


if __name__ == "__main__":   # python -m eai680.emulator.settings: rewrite the docs' tables
    import os

    repo = os.path.join(os.path.dirname(__file__), "..", "..")
    print("\n".join(write_docs(repo)) or "the docs' tables are current")
