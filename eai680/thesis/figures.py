"""The Chapter 4 experiments (Figs. 4-2 to 4-22) and the numbers Chapters 4-5 state, as data.

Each Figure names a case of patches/copying_system.patch, the parameter overrides common
to its panels, its variants (panels a, b, c ...) and the traces it shows. The thesis
prints the figure captions but almost none of the panels' parameter values: those come
from Chapter 5's text, from the few annotation lines the OCR kept under a caption, or are
readings of our own. A reading the thesis does not print is marked ``inferred`` with the
reason next to it.

The comparison rows (QUANTITIES) say what to measure, on which runs, with which
definition; measure.py evaluates them on the runs, so every emulated value is
computed, never typed in. A measure is a small tuple tree built by the helpers below,
e.g. ``pct(peak("4-7a", "e"), peak("4-2a", "e"))``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

#: omega readings for the "increasing frequency" figures (inferred): 0 is the Sec. 4.1
#: normal value, 10 rad/s is Appendix C's, 300 rad/s the only value the Chapter 4
#: annotations print (Figs 4-8, 4-11); 100 rad/s is between. Chapter 5 refers to panels
#: (a) and (d), so there are at least four.
OMEGAS = (0, 10, 100, 300)
OMEGA_WHY = ("the thesis prints no omega for the panels: 0 (Sec. 4.1 normal), 10 (App. C), "
             "300 (the Figs 4-8/4-11 annotations) and 100 between are our readings")
G_A = 0.14   # Sec. 4.1 normal spool valve area gradient, in^2/in


@dataclass(frozen=True)
class Variant:
    """One panel of a figure: parameter overrides on top of the figure's common set.

    ``inferred`` names the value(s) of this panel that are our reading (the figure's
    ``inferred`` says why). ``extra`` variants are not panels of the thesis figure: they
    are runs made only for the comparison notes (an alternative reading tried where the
    emulator disagrees), and are not plotted.
    """

    panel: str
    set: dict = field(default_factory=dict)
    inferred: str = ""
    extra: bool = False
    label: str = ""


@dataclass(frozen=True)
class Figure:
    number: str                 # "4-2"
    caption: str                # as printed, OCR repaired
    case: str                   # base case of the patch
    variants: tuple
    traces: tuple               # labels of the patch, plus "E" = G_m e sin(gamma)
    common: dict = field(default_factory=dict)
    until: float | None = None  # problem seconds; None: the case's
    layout: str = "panels"      # panels: one column per variant; overlay: one column
    annotation: str = ""        # the parameter line printed under the caption, if any
    sources: str = ""           # where the parameters come from
    inferred: str = ""          # what is our reading, and why
    ref: dict = field(default_factory=dict)  # channel -> channel drawn under it, thin grey

    def key(self, v: Variant) -> str:
        return f"{self.number}{v.panel}"

    @property
    def shown(self):
        return tuple(v for v in self.variants if not v.extra)


def _omega_panels(**extra):
    return tuple(Variant(p, {"omega": w, **extra}, inferred="omega" if w else "")
                 for p, w in zip("abcd", OMEGAS))


FIGURES = [
    Figure("4-2", "Effect of Increasing Frequency of the Force Variation on the Spool "
           "Displacement and Criterion: Actuator Extension Under Load Condition B",
           "B-extension", _omega_panels() + (
               Variant("x1", {"F1": 5.6}, extra=True, label="F1 = 5.6 (Sec. 4.1 text)"),),
           ("e", "CTN"),
           sources="Table 4.1 B; X_c = .50 in (Ch. 5); eps = .05 (Sec. 4.1)",
           inferred=OMEGA_WHY),
    Figure("4-3", "Effect of Increasing Frequency of the Force Variation on the Spool "
           "Displacement and Criterion: Actuator Extension Under Load Condition B With "
           "Fluctuating Force Magnitude Ratio of .10",
           "B-extension", _omega_panels(), ("e", "CTN"), common={"eps": 0.10},
           sources="caption: eps = .10 (OCR repeats 'Ratio of .10' mid-caption: dropped)",
           inferred=OMEGA_WHY),
    Figure("4-4", "Effect of Increasing Frequency of the Force Variation on the Spool "
           "Displacement and Criterion: Actuator Retraction Under Load Condition B",
           "B-retraction", _omega_panels(), ("e", "CTN"),
           sources="Table 4.1 B, retraction (slope 47 deg, Sec. 4.1); X_c = .50 in",
           inferred=OMEGA_WHY),
    Figure("4-5", "Effect of Spool Valve Overlap on the Spool Displacement and Criterion: "
           "Actuator Retraction vs. Extension Under Load Condition B",
           "B-retraction", (
               Variant("a", {}, label="retraction, e_o = .001 in"),
               Variant("b", {"Xdot_c": 1.5}, label="extension, e_o = .001 in"),
               Variant("x1", {"Xdot_c": 1.5, "e_o": 0}, extra=True,
                       label="extension, no overlap")),
           ("e", "CTN"), common={"e_o": 0.001},
           sources="caption; Ch. 5: e_o = .001 in",
           inferred="panel order (a) retraction, (b) extension is our reading of "
                    "'Retraction vs. Extension'"),
    Figure("4-6", "Effect of Spool Valve Overlap on the Spool Displacement and Criterion: "
           "Actuator Retraction Under Load Condition B",
           "B-retraction", (
               Variant("a", {"e_o": 0}), Variant("b", {"e_o": 0.001})),
           ("e", "CTN"), layout="overlay",
           sources="Ch. 5: (b) has the .001 in overlap (slope .017), (a) has none (.014)"),
    Figure("4-7", "Effect of Increasing Frequency of the Force Variation on the Spool "
           "Displacement and Criterion: Actuator Extension With Spool Valve Overlap Under "
           "Load Condition B",
           "B-extension", _omega_panels() + (
               Variant("x1", {"omega": 300, "eps": 0.80}, extra=True,
                       label="eps = .80 (eightfold over Fig. 4-3's .10)"),),
           ("e", "CTN"), common={"e_o": 0.001, "eps": 0.40},
           sources="caption; Ch. 5: e_o = .001 in",
           inferred="eps = .40: Ch. 5's 'eightfold increase in the magnitude ratio' over "
                    "Fig. 4-2 (eps = .05); " + OMEGA_WHY),
    Figure("4-8", "Effect of Increasing Spool Valve Area Gradient on the Spool Displacement "
           "and Criterion; Actuator Extension Under Load Condition B",
           "B-extension", (
               Variant("a", {"G_a": G_A}),
               Variant("b", {"G_a": round(G_A * 1.314, 5)}),
               Variant("c", {"G_a": round(G_A * 1.57, 5)})),
           ("e", "CTN"), common={"eps": 0.05, "omega": 300},
           annotation="eps = .05   omega = 300 rad/sec   Theta = 223 deg   X_c = 0 to .50 in.",
           sources="annotation; Ch. 5: G_a +31.4% (b) and +57% (c) over the normal .14"),
    Figure("4-9", "Effect of Increasing Frequency of the Force Variation on the Spool "
           "Displacement and Criterion; Actuator Retraction Under Load Condition C",
           "C-retraction", _omega_panels(), ("e", "CTN"),
           sources="Table 4.1 C; X_c = .50 in (Ch. 5)", inferred=OMEGA_WHY),
    Figure("4-10", "Effect of Increasing Frequency of the Force Variation on the Spool "
           "Displacement and Criterion; Actuator Extension With Spool Valve Overlap Under "
           "Load Condition C With Fluctuating Force Magnitude Ratio of .05",
           "C-extension", _omega_panels(), ("e", "CTN"), common={"e_o": 0.001, "eps": 0.05},
           sources="caption; X_c = .15 in (Ch. 5); e_o = .001 in", inferred=OMEGA_WHY),
    Figure("4-11", "Effect of Decreasing Supply Pressure on the Spool Displacement, "
           "Criterion, and Actuator Displacement; Actuator Extension Under Load Condition A",
           "A-extension", (
               Variant("a", {"P_s": 1500}), Variant("b", {"P_s": 1000})),
           ("e", "CTN", "Y_c"), common={"A_h": 0, "omega": 300, "eps": 0.20},
           ref={"Y_c": "X_c"},
           annotation="A_h = 0 in.^2   omega = 300 rad/sec   eps = .20   Theta = 205 deg",
           sources="annotation (OCR 'eps = 20' read as .20, the value Fig. 4-15 prints); "
                   "Ch. 5: 1500 vs 1000 psi",
           inferred="the thesis's four panels (e and criterion, X_c and Y_c, at each "
                    "pressure) are drawn here as two columns of four traces"),
    Figure("4-12", "Effect of Leakage, Supply Pressure, and Axial Piston Hole Dia. on the "
           "Actuator Displacement; .03 Step Input Under Cutting Force Component and Force "
           "Constant of Load Condition A",
           "step-A", (
               Variant("a", {"P_s": 500, "A_h": 0}),
               Variant("b", {"G_a": round(G_A * 1.314, 5), "A_h": 0}, inferred="G_a"),
               Variant("c", {}),
               Variant("d", {"A_h": 0}),
               Variant("e", {"L_t": 2.5e-3, "A_h": 0})),
           ("Y_c",), layout="overlay", ref={"Y_c": "X_c"},
           sources="Ch. 5: (c) normal; (d) no hole; (a) = (d) at 500 psi; (b) = (d) with G_a "
                   "increased; (e) = (d) with L_t = 2.5e-3 (Ch. 5 on Fig. 4-13)",
           inferred="(b)'s G_a is not printed: +31.4% (.184), the increase of Fig. 4-8(b); "
                    "(a), (b), (e) keep (d)'s A_h = 0 because Ch. 5 compares each with (d)"),
    Figure("4-13", "Effect of Decreasing Actuator Leakage and Axial Piston Hole Dia. on the "
           "Spool Displacement and Criterion; Actuator Extension Under No External Load "
           "Condition",
           "noload-ramp", (
               Variant("a", {}),
               Variant("b", {"L_t": 2.5e-3}, inferred="panel"),
               Variant("c", {"L_t": 2.5e-3, "A_h": 0})),
           ("e", "CTN"), until=0.5,
           sources="Ch. 5: Xdot_c = .86 in/s, no load; (c) L_t = 2.5e-3 and no hole",
           inferred="(b) is not described: leakage reduced with the hole kept is our reading "
                    "of the caption's two changes; run to .5 s to show the 180 deg slope"),
    Figure("4-14", "Effect of Increasing Actuator Mass on the Spool Displacement, Criterion, "
           "and Actuator Displacement; Actuator Extension Under Load Condition A",
           "A-extension", (
               Variant("a", {"m": 0.13}), Variant("b", {"m": 0.26}, inferred="m")),
           ("e", "CTN", "Y_c"), layout="overlay", ref={"Y_c": "X_c"},
           sources="Table 4.1 A; Sec. 4.1 normal values (the caption prints none)",
           inferred="m = .26 (twice the normal .13) is our reading: the thesis prints no value"),
    Figure("4-15", "Effect of Increasing Effective Bulk Modulus on the Workpiece Radial Error "
           "and the Load Pressure; Actuator Extension Under Load Condition A",
           "A-extension", (
               Variant("a", {"beta_e": 0.5e5}), Variant("b", {"beta_e": 2e5})),
           ("E", "P_L"), common={"eps": 0.20, "omega": 300}, layout="overlay",
           annotation="eps = .20   Theta = 205 deg   X_c = 0 to .15 in.",
           sources="annotation (OCR 'fo. 15' read as 'to .15'); Ch. 5: .5e5 vs 2e5 psi",
           inferred="omega = 300 rad/s: the annotation gives eps = .20, which matters only "
                    "with omega > 0, and 300 is the value Fig. 4-11 prints for condition A"),
    Figure("4-16", "Load Pressure Response to Sawtooth Input Under Load Condition D",
           "D-sawtooth", (Variant("", {}),), ("X_c", "P_L"),
           sources="Table 4.1 D: 6 in/s each way", inferred="sawtooth amplitude .15 in "
           "(the patch's reading of Sec. 4.1's X_c)"),
    Figure("4-17", "Load Pressure Response to Sawtooth Input Under Load Condition D; "
           "Actuator Total Leakage Coefficient One Half of Normal Value",
           "D-sawtooth", (Variant("", {"L_t": 2.5e-3}),), ("X_c", "P_L"),
           sources="caption: L_t halved"),
    Figure("4-18", "Load Pressure Response to Sawtooth Input Under Load Condition D; "
           "Actuator Total Leakage Coefficient One Half of Normal Value, Spool Valve Area "
           "Gradient Increased",
           "D-sawtooth", (Variant("", {"L_t": 2.5e-3, "G_a": round(G_A * 1.31, 5)}),),
           ("X_c", "P_L"), sources="caption; Ch. 5: G_a +31%"),
    Figure("4-19", "Effect of Increasing the Fluctuating Force Magnitude Ratio on the Spool "
           "Displacement and Criterion; Actuator Extension With Spool Valve Overlap Under "
           "Load Condition E",
           "E-extension", (
               Variant("a", {"eps": 0.05}),
               Variant("b", {"eps": 0.20}, inferred="eps"),
               Variant("x1", {"eps": 0.05, "e_o": 0}, extra=True, label="no overlap")),
           ("e", "CTN"), common={"e_o": 0.001, "omega": 300}, layout="overlay",
           sources="Table 4.1 E; Ch. 5: e_o = .001 in",
           inferred="eps .05 -> .20 and omega = 300 rad/s are our readings (values the "
                    "thesis prints elsewhere); the caption gives neither"),
    Figure("4-20", "Effect of Increasing the Spool Valve Area Gradient on the Actuator Output "
           "Displacement and Velocity Response to a .06 Step Input Under No Load",
           "step-noload", (
               Variant("a", {"G_a": 0.10}), Variant("b", {"G_a": 0.213})),
           ("Y_c", "Ydot_c"), layout="overlay", ref={"Y_c": "X_c"},
           sources="Ch. 5: G_a .10 vs .213; m = .065 (Fig. 4-22 caption, ERRATA)"),
    Figure("4-21", "Effect of Increasing the Actuator Mass on the Actuator Output "
           "Displacement and Velocity Response to a .06 Step Input Under No Load",
           "step-noload", (
               Variant("a", {"m": 0.065}), Variant("b", {"m": 0.130}),
               Variant("x1", {"m": 0.065, "G_a": 0.213}, extra=True, label="G_a = .213"),
               Variant("x2", {"m": 0.130, "G_a": 0.213}, extra=True, label="G_a = .213")),
           ("Y_c", "Ydot_c"), layout="overlay", ref={"Y_c": "X_c"},
           sources="Ch. 5: m .065 vs .130",
           inferred="G_a is not printed for this figure: the normal .14"),
    Figure("4-22", "Effect of Increasing Actuator Leakage, Axial Piston Hole Dia., and Spool "
           "Valve Area Gradient on the Spool Displacement Response to a .06 Step Input Under "
           "No Load",
           "step-noload", (
               Variant("a", {"G_a": 0.10, "L_t": 2.5e-3, "A_h": 0}, inferred="all"),
               Variant("b", {"G_a": G_A, "L_t": 5e-3, "A_h": 3.25e-5}),
               Variant("c", {"G_a": 0.213, "L_t": 1e-2, "A_h": 6.5e-5}, inferred="all")),
           ("e",), common={"m": 0.065}, layout="overlay",
           annotation="m = .065 lb-sec^2/in.",
           sources="caption; m = .065 from the annotation; Ch. 5: G_a increases (a) -> (c)",
           inferred="the values are not printed: (b) is the normal system, (a) the lower "
                    "values other figures use (G_a .10, L_t 2.5e-3, no hole), (c) G_a .213 "
                    "with L_t and A_h doubled"),
]

#: Runs for Chapter 5 statements that no Chapter 4 figure shows.
SUPPLEMENTARY = [
    Figure("ch5-Gm", "Chapter 5: 'the value of the [linkage] gain had negligible effect on "
           "the criterion' (no figure in the thesis)",
           "B-extension", (
               Variant("a", {"G_m": 2}), Variant("b", {"G_m": 4}), Variant("c", {"G_m": 8}),
               Variant("d", {"G_m": 2, "G_ctn": 4}, label="G_m = 2, criterion pot at G_m = 4"),
               Variant("e", {"G_m": 8, "G_ctn": 4}, label="G_m = 8, criterion pot at G_m = 4")),
           ("e", "CTN"), layout="overlay",
           sources="Ch. 5; the patch's G_ctn is the linkage gain its criterion pot uses",
           inferred="G_m = 2 and 8 are ours; the thesis prints no values"),
]

ALL_FIGURES = FIGURES + SUPPLEMENTARY


# ------------------------------------------------------------------ measures
# Windows: "stroke" = the ramp (0 .. X_total/|Xdot_c|), "plateau" = from the time |e|
# first reaches 95% of its stroke maximum to the ramp's end, "late" = second half of the
# stroke, "tail" = the last 0.1 s of the run, or a (t0, t1) tuple in problem seconds.
def peak(k, tr, w=None):
    return ("maxabs", k, tr, w)


def mean(k, tr, w):
    return ("meanabs", k, tr, w)


def p2p(k, tr, w):
    return ("p2p", k, tr, w)


def slope(k, tr, w="plateau"):
    return ("slope", k, tr, w)


def t_reach(k, tr="e", frac=0.95):
    return ("t_reach", k, tr, frac)


def t_return(k, tr="e", frac=0.05):
    return ("t_return", k, tr, frac)


def ctn_at_return(k, frac=0.05):
    return ("ctn_at_return", k, "e", frac)


def rise(k, tr="Y_c", lo=0.1, hi=0.9):
    return ("rise", k, tr, (lo, hi))


def settle(k, tr="Y_c", band=0.05):
    return ("settle", k, tr, band)


def error(k, w="tail"):
    return ("xmy", k, "", w)                       # mean X_c - Y_c


def ripple(k, ref, tr="e", w="plateau"):
    return ("ripple", k, ref, tr, w)               # p-p of trace(k) - trace(ref)


def after_ramp(k, tr, dt):
    return ("after_ramp", k, tr, dt)               # |trace| at the ramp's end + dt


def first_peak(k, tr="Y_c", w=None):
    return ("first_max_t", k, tr, w)               # time of the first local maximum


def param(k, name):
    return ("param", k, name, None)


def ratio(a, b):
    return ("ratio", a, b)


def pct(a, b):
    return ("pct", a, b)                           # (a/b - 1) * 100


def reduction(a, b):
    return ("reduction", a, b)                     # (1 - a/b) * 100


def share(a, b):
    return ("share", a, b)                         # a/b * 100


def minus(a, b):
    return ("minus", a, b)


def spread(*ms):
    return ("spread", *ms)                         # (max - min)/mean * 100


def omega_keys(fig):
    return [f"{fig}{p}" for p in "abcd"]


@dataclass(frozen=True)
class Quantity:
    """One number (or statement) of the thesis and how the emulator measures it.

    kind: "number" (the thesis prints the value), "derived" (a value the thesis implies,
    with the arithmetic in ``thesis_text``), "claim" (a statement; ``thesis`` is None),
    "parameter" (an input the runs use, read back from the compiled model).
    ``expect``: for a claim, the relation the statement implies for the measured value.
    ``also``: (label, measure) pairs computed and appended to the note: alternative
    definitions or readings tried.
    """

    quantity: str
    figure: str
    thesis: float | None
    unit: str
    measure: tuple
    note: str = ""
    kind: str = "number"
    thesis_text: str = ""
    also: tuple = ()
    expect: tuple = ()          # claims: (op, value) the statement implies, e.g. ("<", 1)


SAW = (0.05, 0.075)   # the second up-stroke of the sawtooth: from the reversal at .05 s
RT = "10%-90% of the final value (mean of the last 10% of the run)"


def also_rise(k):
    """Other rise-time definitions, reported next to the 10-90% one."""
    return (("0-100% (first reach of final)", rise(k, "Y_c", 0.0, 1.0)),
            ("time to 63%", rise(k, "Y_c", 0.0, 0.632)),
            ("time of the first peak of Y_c", first_peak(k)))


QUANTITIES = [
    # ---- condition B, extension and retraction
    Quantity("max spool displacement, condition B extension", "4-2", 0.006, "in",
             peak("4-2a", "e"), "max |e|, panel (a) (omega = 0)",
             also=(("with F1 = 5.6 (Sec. 4.1 text)", peak("4-2x1", "e")),)),
    Quantity("time to reach the max spool displacement", "4-2", 0.05, "s",
             t_reach("4-2a"), "first time e reaches 95% of its stroke maximum",
             also=(("to 90%", t_reach("4-2a", "e", 0.90)), ("to 98%", t_reach("4-2a", "e", 0.98)))),
    Quantity("time for the spool displacement to decrease to zero after the stroke", "4-2",
             0.05, "s", t_return("4-2a"),
             "from the ramp's end to the first |e| <= 5% of its maximum",
             also=(("to 2%", t_return("4-2a", "e", 0.02)),)),
    Quantity("criterion initial slope, extension", "4-2/4-3", 0.0166, "in",
             slope("4-2a", "CTN"), "least-squares slope of CTN over the plateau, 4-2(a); "
             "slope = G_m sin(gamma) |e|",
             also=(("4-3(d)", slope("4-3d", "CTN")), ("with F1 = 5.6", slope("4-2x1", "CTN")))),
    Quantity("criterion initial slope, retraction", "4-4", 0.0139, "in",
             slope("4-4a", "CTN"), "as for 4-2, panel 4-4(a)"),
    Quantity("ratio of criterion slopes, retraction / extension", "4-4 vs 4-2", 0.0139 / 0.0166,
             "", ratio(slope("4-4a", "CTN"), slope("4-2a", "CTN")),
             "Ch. 5: the retraction maximum is less than the extension's", kind="derived",
             thesis_text=".0139/.0166"),
    Quantity("criterion the same in slope as omega and eps increase", "4-2/4-3", 0.0, "%",
             spread(*[slope(k, "CTN") for k in omega_keys("4-2") + omega_keys("4-3")]),
             "spread (max - min)/mean of the plateau slope over 4-2(a-d) and 4-3(a-d)",
             kind="derived", thesis_text="'remains the same'"),
    Quantity("criterion the same in magnitude as omega and eps increase", "4-2/4-3", 0.0, "%",
             spread(*[("final", k, "CTN", None) for k in omega_keys("4-2") + omega_keys("4-3")]),
             "spread of the final CTN over 4-2(a-d) and 4-3(a-d)",
             kind="derived", thesis_text="'remains the same'"),
    # ---- overlap
    Quantity("spool error left at the end of the stroke with overlap, extension", "4-5(b)",
             0.001, "in", after_ramp("4-5b", "e", 0.05), "|e| .05 s after the ramp's end "
             "(the return time Ch. 5 gives); Ch. 5: 'a magnitude equal to the overlap'",
             kind="derived", thesis_text="= e_o",
             also=(("at t = .5 s", ("final", "4-5b", "e", None)),)),
    Quantity("spool error left at the end of the stroke with overlap, retraction", "4-5(a)",
             0.001, "in", after_ramp("4-5a", "e", 0.05), "|e| .05 s after the ramp's end",
             kind="derived", thesis_text="= e_o",
             also=(("at t = .5 s (drifting toward 0 under F1 and the leakage)",
                    ("final", "4-5a", "e", None)),)),
    Quantity("increase of the spool error by the overlap, retraction", "4-6", 20, "%",
             pct(peak("4-6b", "e"), peak("4-6a", "e")), "max |e| of (b) over (a)",
             also=(("plateau means", pct(mean("4-6b", "e", "plateau"),
                                         mean("4-6a", "e", "plateau"))),)),
    Quantity("criterion first-segment slope with overlap, retraction", "4-6(b)", 0.017, "in",
             slope("4-6b", "CTN"), "plateau slope of CTN"),
    Quantity("criterion first-segment slope without overlap, retraction", "4-6(a)", 0.014,
             "in", slope("4-6a", "CTN"), "plateau slope of CTN"),
    Quantity("criterion when the spool returns to zero, with overlap", "4-6(b)", 0.006,
             "in-sec", ctn_at_return("4-6b"),
             "CTN at the first |e| <= 5% of max after the ramp's end",
             also=(("that instant after the ramp's end, s", t_return("4-6b")),
                   ("2% (nan: e has not crossed zero by .5 s)", ctn_at_return("4-6b", 0.02)),
                   ("CTN at the ramp's end + .05 s", ("after_ramp", "4-6b", "CTN", 0.05)))),
    Quantity("criterion when the spool returns to zero, no overlap", "4-6(a)", 0.005,
             "in-sec", ctn_at_return("4-6a"), "as for (b)",
             also=(("2%", ctn_at_return("4-6a", 0.02)),
                   ("CTN at the ramp's end + .05 s", ("after_ramp", "4-6a", "CTN", 0.05)))),
    Quantity("increase of the max spool error by the overlap, extension", "4-7(a) vs 4-2(a)",
             7, "%", pct(peak("4-7a", "e"), peak("4-2a", "e")), "max |e|, omega = 0 panels",
             also=(("plateau means", pct(mean("4-7a", "e", "plateau"),
                                         mean("4-2a", "e", "plateau"))),)),
    Quantity("peak-to-peak spool fluctuation, eps = .40", "4-7(d)", 0.0014, "in",
             ripple("4-7d", "4-7a"), "max - min over the plateau of e(d) - e(a) (the "
             "fluctuation alone, omega = 300 minus omega = 0)",
             also=(("4-7(c), omega = 100", ripple("4-7c", "4-7a")),
                   ("4-7(b), omega = 10", ripple("4-7b", "4-7a")),
                   ("4-2(d), eps = .05", ripple("4-2d", "4-2a")),
                   ("eps = .80, omega = 300", ripple("4-7x1", "4-7a")),
                   ("4-7(d) max - min of e itself", p2p("4-7d", "e", "plateau")))),
    # ---- area gradient
    Quantity("reduction of the average spool displacement, G_a +31.4%", "4-8(b) vs (a)", 27,
             "%", reduction(mean("4-8b", "e", "stroke"), mean("4-8a", "e", "stroke")),
             "mean |e| over the extension stroke (the ramp)",
             also=(("max |e|", reduction(peak("4-8b", "e"), peak("4-8a", "e"))),
                   ("1 - 1/1.314 (flow gain alone)", ("const", 100 * (1 - 1 / 1.314))))),
    Quantity("reduction of the spool displacement error, G_a +57%", "4-8(c) vs (a)", 40, "%",
             reduction(mean("4-8c", "e", "stroke"), mean("4-8a", "e", "stroke")),
             "mean |e| over the stroke",
             also=(("max |e|", reduction(peak("4-8c", "e"), peak("4-8a", "e"))),
                   ("1 - 1/1.57", ("const", 100 * (1 - 1 / 1.57))))),
    # ---- condition C
    Quantity("max spool displacement, extension (4-10) / retraction (4-9), condition C",
             "4-10 vs 4-9", 2.0, "", ratio(peak("4-10a", "e"), peak("4-9a", "e")),
             "max |e|, omega = 0 panels (4-10 has the .001 in overlap)",
             also=(("omega = 300 panels", ratio(peak("4-10d", "e"), peak("4-9d", "e"))),)),
    Quantity("spool error remaining after the stroke, condition C retraction", "4-9", None,
             "in", mean("4-9a", "e", "tail"), "mean |e| over the last .1 s, 4-9(a); "
             "Ch. 5: 'the spool does not return to zero'", kind="claim",
             thesis_text="not zero", expect=(">", 2e-4)),
    Quantity("force-frequency ripple at the spool after / during the stroke, condition C",
             "4-9", None, "", ratio(ripple("4-9d", "4-9a", "e", "tail"),
                                    ripple("4-9d", "4-9a", "e", "plateau")),
             "p-p of e(d) - e(a) (omega = 300 minus omega = 0) over the last .1 s, over the "
             "plateau's; near 1: the ripple stays as large after the stroke",
             kind="claim", expect=(">", 0.5),
             thesis_text="present 'both during and at the end of the stroke'",
             also=(("after the stroke, in", ripple("4-9d", "4-9a", "e", "tail")),
                   ("condition B, 4-4(d), after the stroke, in",
                    ripple("4-4d", "4-4a", "e", "tail")))),
    # ---- supply pressure, condition A
    Quantity("max spool displacement at 1500 psi", "4-11(a)", 0.009, "in", peak("4-11a", "e"),
             "max |e| (includes the omega = 300 ripple)",
             also=(("plateau mean", mean("4-11a", "e", "plateau")),)),
    Quantity("max spool displacement at 1000 psi", "4-11(b)", 0.0115, "in", peak("4-11b", "e"),
             "max |e|", also=(("plateau mean", mean("4-11b", "e", "plateau")),)),
    Quantity("mean spool displacement after the stroke, 1500 psi", "4-11(a)", 0.002, "in",
             mean("4-11a", "e", "tail"), "mean |e| over the last .1 s (t = .2 .. .3 s)"),
    Quantity("mean spool displacement after the stroke, 1000 psi", "4-11(b)", 0.0025, "in",
             mean("4-11b", "e", "tail"), "mean |e| over the last .1 s"),
    # ---- step under condition A
    Quantity("increase of rise time, P_s 1500 -> 500 psi", "4-12(a) vs (d)", 0.05, "s",
             minus(rise("4-12a"), rise("4-12d")), "Y_c rise time " + RT,
             also=(("0-100%", minus(rise("4-12a", "Y_c", 0, 1), rise("4-12d", "Y_c", 0, 1))),
                   ("(a) 10-90%", rise("4-12a")), ("(d) 10-90%", rise("4-12d")))),
    Quantity("final average displacement error, 1500 psi", "4-12(d)", 0.008, "in",
             error("4-12d"), "mean X_c - Y_c over the last .1 s"),
    Quantity("final average displacement error, 500 psi", "4-12(a)", 0.015, "in",
             error("4-12a"), "mean X_c - Y_c over the last .1 s"),
    Quantity("effect of removing the piston hole on the step response", "4-12(c) vs (d)", 0.0,
             "%", ("maxdiff", "4-12c", "4-12d", "Y_c"),
             "max |Y_c(c) - Y_c(d)| as % of max |Y_c(d)|", kind="derived",
             thesis_text="'no noticeable change'"),
    Quantity("rise time with G_a increased minus normal", "4-12(b) vs (d)", None, "s",
             minus(rise("4-12b"), rise("4-12d")), "Ch. 5: increasing G_a decreases the rise "
             "time and the max displacement error", kind="claim", thesis_text="< 0",
             expect=("<", 0),
             also=(("max error change, in", minus(("maxxmy", "4-12b", "", None),
                                                  ("maxxmy", "4-12d", "", None))),)),
    Quantity("rise time with L_t halved minus normal", "4-12(e) vs (d)", None, "s",
             minus(rise("4-12e"), rise("4-12d")), "Ch. 5: reducing L_t also decreases them",
             kind="claim", thesis_text="< 0", expect=("<", 0),
             also=(("max error change, in", minus(("maxxmy", "4-12e", "", None),
                                                  ("maxxmy", "4-12d", "", None))),)),
    # ---- no load
    Quantity("max spool displacement, no load, .86 in/s", "4-13(a)", 0.0025, "in",
             peak("4-13a", "e"), "max |e|"),
    Quantity("growth of the oscillation on the 180 deg slope, L_t 2.5e-3 and no hole",
             "4-13(c)", None, "", ratio(p2p("4-13c", "e", (0.4, 0.5)),
                                        p2p("4-13c", "e", (0.25, 0.35))),
             "p-p of e over t = .4-.5 s / over .25-.35 s (> 1: growing, unstable)",
             kind="claim", thesis_text="unstable", expect=(">", 1),
             also=(("same for (a)", ratio(p2p("4-13a", "e", (0.4, 0.5)),
                                          p2p("4-13a", "e", (0.25, 0.35)))),
                   ("(c) p-p over .4-.5 s, in", p2p("4-13c", "e", (0.4, 0.5))))),
    # ---- mass, bulk modulus
    Quantity("change of the spool response with the mass doubled", "4-14", 0.0, "%",
             ("maxdiff", "4-14b", "4-14a", "e"), "max |e(b) - e(a)| as % of max |e(a)|",
             kind="derived", thesis_text="'no noticeable changes'"),
    Quantity("workpiece radial error early in the stroke, 2e5 / .5e5 psi", "4-15", None, "",
             ratio(("at", "4-15b", "E", 0.01), ("at", "4-15a", "E", 0.01)),
             "E at t = .01 s, (b) over (a)", kind="claim", thesis_text="< 1 ('decreases')",
             expect=("<", 1),
             also=(("at t = .02 s", ratio(("at", "4-15b", "E", 0.02), ("at", "4-15a", "E", 0.02))),)),
    Quantity("max workpiece radial error, 2e5 / .5e5 psi", "4-15", 1.0, "",
             ratio(peak("4-15b", "E", "stroke"), peak("4-15a", "E", "stroke")),
             "max |E| over the stroke, (b) over (a)", kind="derived",
             thesis_text="'does not reduce the maximum'"),
    # ---- sawtooth
    Quantity("load-pressure swing after a reversal, L_t halved / normal", "4-17 vs 4-16",
             None, "", ratio(("swing", "4-17", "P_L", SAW), ("swing", "4-16", "P_L", SAW)),
             "first local max of P_L after the reversal at t = .05 s minus the dip that "
             "follows it", kind="claim", expect=(">", 1),
             thesis_text="> 1 ('increase in pressure fluctuations')",
             also=(("4-16 swing, psi", ("swing", "4-16", "P_L", SAW)),
                   ("4-17 swing, psi", ("swing", "4-17", "P_L", SAW)))),
    Quantity("load-pressure swing after a reversal, L_t halved and G_a +31% / normal",
             "4-18 vs 4-16", None, "",
             ratio(("swing", "4-18", "P_L", SAW), ("swing", "4-16", "P_L", SAW)),
             "as for 4-17", kind="claim", expect=(">", 1),
             thesis_text="> 1 ('at the expense of the effective damping')"),
    Quantity("load-pressure rise time after a reversal, L_t halved / normal", "4-17 vs 4-16",
             None, "", ratio(first_peak("4-17", "P_L", SAW), first_peak("4-16", "P_L", SAW)),
             "time from the reversal at .05 s to the first peak of P_L", kind="claim",
             expect=("<", 1), thesis_text="< 1 ('rise time has been decreased')",
             also=(("4-16, s", first_peak("4-16", "P_L", SAW)),
                   ("4-17, s", first_peak("4-17", "P_L", SAW)))),
    Quantity("load-pressure rise time after a reversal, L_t halved and G_a +31% / normal",
             "4-18 vs 4-16", None, "",
             ratio(first_peak("4-18", "P_L", SAW), first_peak("4-16", "P_L", SAW)),
             "as for 4-17", kind="claim", expect=("<", 1),
             thesis_text="< 1 ('rise time has been decreased')",
             also=(("4-18, s", first_peak("4-18", "P_L", SAW)),)),
    # ---- finishing with overlap
    Quantity("share of the overlap in the spool error during the stroke", "4-19", 80, "%",
             share(param("4-19a", "e_o"), mean("4-19a", "e", "late")),
             "e_o / mean |e| over the second half of the stroke, 4-19(a)",
             also=(("(e - e without overlap)/e",
                    share(minus(mean("4-19a", "e", "late"), mean("4-19x1", "e", "late")),
                          mean("4-19a", "e", "late"))),)),
    Quantity("share of the overlap in the spool error at the end of the stroke", "4-19", 100,
             "%", share(param("4-19a", "e_o"), mean("4-19a", "e", "tail")),
             "e_o / mean |e| over the last .1 s"),
    Quantity("extra spool error from eps .05 -> .20", "4-19(b) vs (a)", None, "%",
             pct(peak("4-19b", "e", "stroke"), peak("4-19a", "e", "stroke")),
             "max |e| over the stroke", kind="claim", thesis_text="'not significant'",
             expect=("<", 10)),
    # ---- steps under no load
    Quantity("rise time, G_a = .10", "4-20(a)", 0.03, "s", rise("4-20a"), "Y_c " + RT,
             also=also_rise("4-20a")),
    Quantity("rise time, G_a = .213", "4-20(b)", 0.01, "s", rise("4-20b"), "Y_c " + RT,
             also=also_rise("4-20b")),
    Quantity("settling time, G_a = .213 / G_a = .10", "4-20", None, "",
             ratio(settle("4-20b"), settle("4-20a")), "5% settling time of Y_c, (b) over (a)",
             kind="claim", thesis_text="'greatly increased'",
             expect=(">", 1.5)),
    Quantity("rise time, m = .065", "4-21(a)", 0.012, "s", rise("4-21a"), "Y_c " + RT + "; G_a .14",
             also=also_rise("4-21a") + (("with G_a = .213", rise("4-21x1")),)),
    Quantity("rise time, m = .130", "4-21(b)", 0.015, "s", rise("4-21b"), "Y_c " + RT + "; G_a .14",
             also=also_rise("4-21b") + (("with G_a = .213", rise("4-21x2")),)),
    Quantity("spool error fall time (90% -> 10%), G_a .10 / .213", "4-22(a) vs (c)", None, "",
             ratio(("fall", "4-22a", "e", None), ("fall", "4-22c", "e", None)),
             "fall time of e from 90% to 10% of its initial .015 in, (a) over (c)",
             kind="claim", thesis_text="'increased rise time ... as the area gradient is "
             "increased' (< 1 if read literally)", expect=("<", 1)),
    # ---- Chapter 5, no figure
    Quantity("change of the criterion, G_m 2 -> 8 (criterion pot follows G_m)", "ch5-Gm",
             0.0, "%", pct(("final", "ch5-Gmc", "CTN", None), ("final", "ch5-Gma", "CTN", None)),
             "final CTN, G_ctn = G_m (the patch's default)", kind="derived",
             thesis_text="'negligible effect'"),
    Quantity("change of the criterion, G_m 2 -> 8 (criterion pot fixed at 4)", "ch5-Gm",
             0.0, "%", pct(("final", "ch5-Gme", "CTN", None), ("final", "ch5-Gmd", "CTN", None)),
             "final CTN, G_ctn = 4: the analog integrating |e| times a fixed factor",
             kind="derived", thesis_text="'negligible effect'"),
]

#: Inputs the thesis prints, read back from the compiled runs (a check of the patch and
#: of the figure data against Sec. 4.1 and Table 4.1).
PARAMETERS = [
    Quantity(f"{name} (Sec. 4.1)", "4.1", v, u, param("4-14a", name), "normal system, case "
             "A-extension", kind="parameter")
    for name, v, u in (("V_o", 7, "in^3"), ("C_d", 0.61, ""), ("B", 0.20, "lb-sec/in"),
                       ("A", 1, "in^2"), ("rho", 0.78e-4, "lb-sec^2/in^4"),
                       ("beta_e", 1e5, "psi"), ("eps", 0.05, ""), ("L_t", 5e-3, "in^3/sec/psi"),
                       ("omega", 0, "rad/sec"), ("A_h", 3.25e-5, "in^2"), ("P_s", 1500, "psi"),
                       ("m", 0.13, "lb-sec^2/in"), ("gamma", 45, "deg"), ("G_m", 4, ""),
                       ("Xdot_c", 1.5, "in/sec"), ("X_total", 0.15, "in"), ("G_a", 0.14, "in^2/in"),
                       ("e_o", 0, "in"))
] + [
    Quantity(f"{name}, condition {c} (Table 4.1)", "T4.1", v, u, param(k, name),
             f"run {k}", kind="parameter")
    for c, k, vals in (("A", "4-14a", (132, 101, 1.5)), ("B", "4-2a", (5.0, 47, 1.5)),
                       ("C", "4-10a", (169, 141, 1.5)), ("D", "4-16", (17, 28, 6)),
                       ("E", "4-19a", (1.6, 9, 0.17)))
    for name, v, u in zip(("F1", "F2", "Xdot_c"), vals, ("lb/rev", "lb-sec/in-rev", "in/sec"))
] + [
    Quantity("F1 of condition B, Sec. 4.1 text", "4.1", 5.6, "lb/rev", param("4-2a", "F1"),
             "the patch uses Table 4.1's 5.0 (ERRATA: Ch. 5's 'thirty-four times' = 169/5.0)",
             kind="parameter"),
    Quantity("X_c total, condition B figures (Ch. 5)", "4-2", 0.50, "in",
             param("4-2a", "X_total"), "", kind="parameter"),
    Quantity("F1 condition C / condition B ('thirty-four times')", "4-9", 34, "",
             ratio(param("4-9a", "F1"), param("4-2a", "F1")), "", kind="parameter"),
    Quantity("G_a increase, Fig. 4-8(b)", "4-8", 31.4, "%",
             pct(param("4-8b", "G_a"), param("4-8a", "G_a")), "", kind="parameter"),
    Quantity("G_a increase, Fig. 4-8(c)", "4-8", 57, "%",
             pct(param("4-8c", "G_a"), param("4-8a", "G_a")), "", kind="parameter"),
    Quantity("supply pressure reduction, Fig. 4-11", "4-11", 33, "%",
             reduction(param("4-11b", "P_s"), param("4-11a", "P_s")), "", kind="parameter"),
    Quantity("linkage rate, no load (Fig. 4-13)", "4-13", 0.86, "in/sec",
             param("4-13a", "Xdot_c"), "", kind="parameter"),
    Quantity("leakage coefficient, Figs 4-12(e), 4-13(c)", "4-13", 2.5e-3, "in^3/sec/psi",
             param("4-13c", "L_t"), "", kind="parameter"),
    Quantity("G_a increase, Fig. 4-18", "4-18", 31, "%",
             pct(param("4-18", "G_a"), param("4-16", "G_a")), "", kind="parameter"),
    Quantity("step size, Fig. 4-12", "4-12", 0.03, "in", param("4-12c", "X_total"), "",
             kind="parameter"),
    Quantity("step size, Figs 4-20 to 4-22", "4-20", 0.06, "in", param("4-20a", "X_total"),
             "", kind="parameter"),
]


def series(r, name: str):
    """A trace a figure can show, in problem units: a label of the patch, or one of
    E = G_m e sin(gamma) (the workpiece radial error) and xmy = X_c - Y_c."""
    p = r.model.values.params
    if name == "E":
        return r.trace("e") * p["G_m"] * math.sin(math.radians(p["gamma"]))
    if name == "xmy":
        return r.trace("X_c") - r.trace("Y_c")
    return r.trace(name)


def figure(number: str) -> Figure:
    for f in ALL_FIGURES:
        if f.number == number:
            return f
    raise KeyError(number)
