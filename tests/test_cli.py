"""The eai680 command end to end: in process through eai680.tools.cli.main, and as
``python -m eai680.tools.cli`` in a subprocess.

Exit codes: 0 ok, 2 bad input of any kind (with a one-line reason, never a
traceback), 3 with --strict when anything overloaded.
"""
from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from eai680.emulator.report import OVERLOAD_COLUMNS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

OVERLOADING = """\
[machine]
until = 1
sample = 0.1
[elements]
A001 int in=-1 label=[x/1]
P001 pot in=A001 k=0.2
A002 sum in=P001:10 label=[-y/2]
"""


def read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def columns(path):
    header, rows = read_csv(path)
    return {name: np.array([float(r[i]) for r in rows]) for i, name in enumerate(header)}


def one_line_reason(err):
    """stderr holds exactly one non-empty line, and no traceback."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------------ run
def test_run_writes_trace_and_overloads(cli, patches_dir, tmp_path):
    out = tmp_path / "out"
    rc, stdout, err = cli("run", patches_dir / "first_order_decay.patch", "--out", out)
    assert (rc, err) == (0, "")
    assert (f"wrote {out / 'trace.csv'}, {out / 'trace.units.csv'}, "
            f"{out / 'overloads.csv'} and {out / 'run.csv'}") in stdout
    header, rows = read_csv(out / "trace.csv")
    # T, t, each label in problem units, then every analog output in MU, in file order
    assert header == ["T", "t", "v", "P002", "A001", "P001"]
    assert len(rows) == 501                      # 0 .. 0.1 s every 0.0002 s
    c = columns(out / "trace.csv")
    assert_allclose(c["T"], 100 * c["t"], rtol=1e-9)      # B_s = 100
    assert_allclose(c["t"], np.arange(501) * 0.0002, rtol=1e-9, atol=1e-15)
    # 10 significant digits in the file; the run itself is good to ~1.5e-8 relative
    assert_allclose(c["v"], 80 * np.exp(-c["t"] / 0.02), rtol=5e-8)
    assert_allclose(c["v"], 100 * c["A001"], rtol=1e-9)   # [v/100]
    assert_allclose(c["P001"], 0.5 * c["A001"], rtol=1e-9)
    assert np.all(c["P002"] == -0.8)
    assert read_csv(out / "overloads.csv") == (list(OVERLOAD_COLUMNS), [])
    assert list(OVERLOAD_COLUMNS) == ["element", "label", "first_T", "first_t", "peak_MU",
                                      "time_over"]


def test_trace_columns_leave_out_comparators(cli, patches_dir, tmp_path):
    rc, _, _ = cli("run", patches_dir / "bouncing_ball.patch", "--out", tmp_path, "--until", 0.1)
    assert rc == 0
    header, _ = read_csv(tmp_path / "trace.csv")
    assert header == ["T", "t", "v", "y", "a_c", "P001", "A001", "P002", "P004", "A002", "S01",
                      "P003", "A003"]


def test_overloads_csv_and_strict(cli, write_patch, tmp_path):
    path = write_patch(OVERLOADING)
    rc, stdout, _ = cli("run", path, "--out", tmp_path / "a")
    assert rc == 0                               # an overload is a finding, not an error
    assert "OVERLOAD (|out| > 1 MU) on 1 amplifier(s):" in stdout
    header, rows = read_csv(tmp_path / "a" / "overloads.csv")
    assert header == list(OVERLOAD_COLUMNS)
    [(element, label, first_T, first_t, peak, time_over)] = rows
    assert (element, label) == ("A002", "[-y/2]")
    assert float(first_T) == pytest.approx(0.5, abs=1e-7)   # 2T > 1 from T = 0.5
    assert float(first_t) == pytest.approx(0.5, abs=1e-7)
    assert float(peak) == pytest.approx(2.0, rel=1e-5)
    assert float(time_over) == pytest.approx(0.5, abs=1e-7)
    rc, _, _ = cli("run", path, "--out", tmp_path / "b", "--strict")
    assert rc == 3


def test_strict_is_0_without_overloads(cli, patches_dir, tmp_path):
    rc, _, _ = cli("run", patches_dir / "integrator_chain.patch", "--out", tmp_path, "--strict")
    assert rc == 0


def test_case_set_and_until(cli, patches_dir, tmp_path):
    p = patches_dir / "first_order_decay.patch"
    rc, stdout, _ = cli("run", p, "--case", "slow", "--until", 0.1, "--out", tmp_path / "a")
    assert rc == 0
    assert "case slow: t = 0..0.1 s problem time" in stdout
    a = columns(tmp_path / "a" / "trace.csv")
    assert a["t"][-1] == pytest.approx(0.1, abs=1e-12)
    assert_allclose(a["v"], 80 * np.exp(-a["t"] / 0.05), rtol=5e-8)
    # --set of a parameter recomputes the pots that use it: the same run as the case
    rc, _, _ = cli("run", p, "--set", "R=50e3", "--set", "until=0.1", "--out", tmp_path / "b")
    assert rc == 0
    b = columns(tmp_path / "b" / "trace.csv")
    assert_allclose(b["v"], a["v"], rtol=1e-9)
    # --set of a pot id overrides its setting; of a machine setting, the machine
    rc, _, _ = cli("run", p, "--set", "P001=0.25", "--set", "sample=0.001", "--out",
                   tmp_path / "c")
    assert rc == 0
    c = columns(tmp_path / "c" / "trace.csv")
    assert len(c["t"]) == 101
    assert_allclose(c["v"], 80 * np.exp(-0.25 * c["T"]), rtol=5e-8)


def test_run_prints_warnings(cli, write_patch, tmp_path):
    path = write_patch("[elements]\nP001 pot in=+1 k=0.005 label=[p/1]\n")
    rc, _, err = cli("run", path, "--out", tmp_path)
    assert rc == 0
    assert err == f"{path}:2:18: warning: pot P001 setting 0.005 is below 0.01 (poor accuracy)\n"


def test_run_fault_is_exit_2_with_the_element_and_time(cli, write_patch, tmp_path):
    path = write_patch("[elements]\nA001 int in=+1\nP001 pot in=+1 k=0.1\n"
                       "A002 hg in=P001, A001 fb=M01\nM01 mul x=A002 y=A002\n")
    rc, _, err = cli("run", path, "--out", tmp_path)
    assert rc == 2
    line = one_line_reason(err)
    assert line.startswith("run fault: A002 at T=")
    assert "square-root form with input" in line


# ---------------------------------------------------------------------- check
def test_check_clean(cli, patches_dir):
    p = patches_dir / "mass_spring.patch"
    rc, stdout, err = cli("check", p)
    assert (rc, err) == (0, "")
    assert stdout == f"{p}: ok (7 elements, 4 cases, 0 warnings)\n"


def test_check_lists_every_error(cli, write_patch):
    path = write_patch("[parameters]\na = 1 +\n[elements]\nP001 pot in=+1 k=0.5 k=2\n"
                       "A001 sum in=P001:3\n")
    rc, stdout, err = cli("check", path)
    assert rc == 2
    assert stdout == ""
    assert err.splitlines() == [
        f"{path}:2:5: expected an arithmetic expression, could not read '1 +'",
        f"{path}:4:22: field 'k' given twice",
        "2 errors",
    ]


def test_check_compile_errors_of_every_case(cli, write_patch):
    path = write_patch("[parameters]\nk1 = 0.5\n[case a]\nk1 = 2\n[case b]\nk1 = 3\n"
                       "[elements]\nP001 pot in=+1 k=k1\nA001 sum in=P001 label=[y/1]\n")
    rc, _, err = cli("check", path)
    assert rc == 2
    assert err.splitlines() == [
        f"{path}:8:18: pot P001 setting 2 is outside 0..1 (case 'a'): divide the grouping by 10 "
        "and use a gain-10 input",
        f"{path}:8:18: pot P001 setting 3 is outside 0..1 (case 'b'): divide the grouping by 10 "
        "and use a gain-10 input",
        "2 errors",
    ]


def test_check_covers_the_run_without_a_case(cli, write_patch):
    path = write_patch("[parameters]\nk1 = 2\n[case ok]\nk1 = 0.5\n"
                       "[elements]\nP001 pot in=+1 k=k1\nA001 sum in=P001 label=[y/1]\n")
    rc, _, _ = cli("check", path)
    assert rc == 2


# ------------------------------------------------------------------ bad input
BAD_PATCHES = [
    ("empty", b"", "{p}:1:1: empty patch: expected [parameters], [elements] and other sections"),
    ("binary", bytes(range(256)) * 4, "error: {p}: binary data, expected a text patch file"),
    ("not-utf8", b"[elements]\n\xff\xfe\n", "error: {p}:2: not UTF-8 text, expected a text "
                                           "patch file"),
    ("typo", b"[elemnts]\n", "{p}:1:1: unknown section '[elemnts]' (expected [machine], "
                             "[parameters], [case NAME], [elements] or [equations])"),
    ("kind-typo", b"[elements]\nP001 pott in=+1 k=0.5\n",
     "{p}:2:6: unknown element kind 'pott' (expected one of pot, sum, int, hg, mul, abs, dz, "
     "fn, cmp, switch)"),
    ("import", b"[parameters]\na = __import__('os').system('x')\n",
     "{p}:2:5: only plain function calls such as sqrt(x) are allowed (expected one of abs, "
     "cos, degrees, exp, log, log10, max, min, radians, sgn, sin, sqrt, tan)"),
    ("class", b"[elements]\nP001 pot in=+1 k=().__class__\n",
     "{p}:2:18: attribute access ('.__class__') is not allowed: only numbers, parameter "
     "names, + - * / **, comparisons, 'a if c else b' and simple functions"),
]


@pytest.mark.parametrize("command", ["check", "run"])
@pytest.mark.parametrize("data, reason", [b[1:] for b in BAD_PATCHES],
                         ids=[b[0] for b in BAD_PATCHES])
def test_bad_patch_is_exit_2_with_the_reason(cli, tmp_path, command, data, reason):
    p = tmp_path / "bad.patch"
    p.write_bytes(data)
    argv = [command, p] + (["--out", tmp_path / "out"] if command == "run" else [])
    rc, stdout, err = cli(*argv)
    assert rc == 2
    assert "Traceback" not in err
    lines = err.splitlines()
    reason = reason.format(p=p)
    if reason.endswith(": "):          # only where: file:line:col
        assert lines[0].startswith(reason) and len(lines[0]) > len(reason)
    else:
        assert lines[0] == reason
    assert lines[1:] in ([], ["1 error"])
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, reason", [
    (["check", "{d}/none.patch"], "error: {d}/none.patch: no such file"),
    (["check", "{d}"], "error: {d}: is a directory, expected a patch file"),
    (["run", "{P}", "--case", "nope"], "error: {P}: no case 'nope' (cases: slow)"),
    (["run", "{P}", "--set", "R"], "error: --set R: expected NAME=VALUE"),
    (["run", "{P}", "--set", "zz=1"], "error: --set zz: not a parameter, pot or machine setting "
                                      "of {P}"),
    (["run", "{P}", "--set", "R=().__class__"], "error: --set R=().__class__: attribute access "
     "('.__class__') is not allowed: only numbers, parameter names, + - * / **, comparisons, "
     "'a if c else b' and simple functions"),
    (["run", "{P}", "--set", "R=__import__('os').system('x')"], None),
    (["run", "{P}", "--until", "-1"], "error: --until -1.0: expected a positive number of "
                                      "problem seconds"),
    (["run", "{P}", "--set", "time_scale=0"], "error: machine setting 'time_scale' must be > 0, "
                                              "got 0 (from --set time_scale)"),
    (["run", "{P}", "--set", "P001=2"], "{P}:{L}:23: pot P001 setting 2 is outside 0..1 (set by "
     "--set): divide the grouping by 10 and use a gain-10 input"),
])
def test_bad_command_line_is_exit_2_with_one_line(cli, patches_dir, tmp_path, argv, reason):
    P = patches_dir / "first_order_decay.patch"
    L = 1 + P.read_text().splitlines().index(
        "P001  pot  in=A001  k=1/(B_s*tau)         # 0.5")     # the line the error names
    argv = [a.format(d=tmp_path, P=P) for a in argv] + ["--out", tmp_path / "o"] * (
        argv[0] == "run")
    rc, _, err = cli(*argv)
    assert rc == 2
    assert "Traceback" not in err
    if reason is not None:
        assert err.splitlines()[0] == reason.format(d=tmp_path, P=P, L=L)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv", [[], ["frobnicate"], ["run"], ["run", "x.patch", "--until", "x"]])
def test_usage_errors_are_exit_2(cli, argv):
    rc, _, err = cli(*argv)
    assert rc == 2
    assert "Traceback" not in err


def test_unwritable_out_is_exit_2(cli, patches_dir, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    rc, _, err = cli("run", patches_dir / "integrator_chain.patch", "--out", blocker / "sub")
    assert rc == 2
    one_line_reason(err)


def test_wrong_number_of_arguments_is_exit_2(cli, write_patch):
    rc, _, err = cli("check", write_patch("[elements]\nP001 pot in=+1 k=sqrt(0.1, 2)\n"))
    assert rc == 2
    assert "Traceback" not in err


def test_absurd_number_of_trace_rows_is_exit_2(cli, patches_dir, tmp_path):
    rc, _, err = cli("run", patches_dir / "integrator_chain.patch", "--set", "sample=1e-12",
                     "--out", tmp_path)
    assert rc == 2
    one_line_reason(err)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_non_positive_tolerance_is_refused(cli, patches_dir, tmp_path):
    rc, _, err = cli("run", patches_dir / "integrator_chain.patch", "--set", "rtol=0",
                     "--set", "atol=0", "--out", tmp_path)
    assert rc == 2
    assert "rtol" in one_line_reason(err)


def test_zero_divisor_check_prints_only_the_diagnostic(write_patch):
    path = write_patch("[elements]\nP002 pot in=+1 k=0\nA003 hg in=+1 fb=M04\n"
                       "M04 mul x=A003 y=P002\n")
    p = python_m("check", path)          # a subprocess: pytest would swallow the warning
    assert p.returncode == 2
    assert p.stderr.splitlines() == [
        f"{path}:3:1: A003: division form with divisor 0 MU (needs < 0) at IC (the real "
        "circuit latches up)", "1 error"]


def test_trace_column_names_are_unique(cli, write_patch, tmp_path):
    """A label named like an element id would give two 'A001' columns: refused at compile."""
    path = write_patch("[elements]\nP001 pot in=+1 k=0.5 label=[A001/1]\nA001 sum in=P001\n")
    rc, _, err = cli("run", path, "--out", tmp_path)
    assert rc == 2
    assert err.splitlines()[0] == (f"{path}:2:28: P001 label [A001/1]: 'A001' is also an "
                                   "element id; a trace column would be ambiguous")
    rc, _, _ = cli("run", write_patch("[elements]\nP001 pot in=+1 k=0.5 label=[y/1]\n"
                                      "A001 sum in=P001\n"), "--out", tmp_path)
    header, _ = read_csv(tmp_path / "trace.csv")
    assert len(set(header)) == len(header) == 5


# ------------------------------------------------------------------ subprocess
def python_m(*argv, cwd=ROOT):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "eai680.tools.cli", *map(str, argv)],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=120)


def test_subprocess_run_and_check(patches_dir, tmp_path):
    p = python_m("run", patches_dir / "sine_generator.patch", "--until", 2 * math.pi / 10,
                 "--out", tmp_path, "--strict")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    c = columns(tmp_path / "trace.csv")
    assert_allclose(c["sin_wt"], np.sin(10 * c["t"]), rtol=0, atol=1e-8)
    p = python_m("check", patches_dir / "bouncing_ball.patch")
    assert (p.returncode, p.stdout) == (0, f"{patches_dir / 'bouncing_ball.patch'}: ok "
                                           "(9 elements, 0 cases, 0 warnings)\n")


def test_subprocess_bad_input_never_tracebacks(tmp_path):
    junk = tmp_path / "junk.patch"
    junk.write_bytes(os.urandom(64) + b"\x00")
    for argv in (["check", junk], ["run", junk, "--out", tmp_path / "o"],
                 ["check", tmp_path / "missing.patch"]):
        p = python_m(*argv)
        assert p.returncode == 2
        assert "Traceback" not in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1
    chain = os.path.join(ROOT, "patches", "integrator_chain.patch")
    p = python_m("run", chain, "--out", tmp_path / "s",
                 "--set", "P001=1")        # integrator_chain has no pots: not a name of it
    assert (p.returncode, p.stderr.strip()) == (2, "error: --set P001: not a parameter, pot or "
                                                   "machine setting of "
                                                   f"{chain}")


# ------------------------------------------------------------ issues 7.11, 7.14, 12.7, 12.8
def test_check_takes_several_files(cli, patches_dir, tmp_path):
    bad = tmp_path / "bad.patch"
    bad.write_text("[elements]\nP001 pot in=+1 k=2\nA001 sum in=P001 label=[y/1]\n")
    good = patches_dir / "first_order_decay.patch"
    rc, out, err = cli("check", good, bad, tmp_path / "missing.patch")
    assert rc == 2
    assert out.startswith(f"{good}: ok (")
    assert f"{bad}:2:18: pot P001 setting 2 is outside 0..1" in err
    assert f"error: {tmp_path / 'missing.patch'}: no such file" in err


def test_check_reads_a_pipe_once(cli, patches_dir):
    """`eai680 check <(cat P)` said "empty patch": the file was read twice."""
    r, w = os.pipe()
    os.write(w, (patches_dir / "first_order_decay.patch").read_bytes())
    os.close(w)
    try:
        rc, out, err = cli("check", f"/dev/fd/{r}")
    finally:
        os.close(r)
    assert (rc, err) == (0, "") and out.startswith(f"/dev/fd/{r}: ok (3 elements, 1 cases")


def test_a_case_independent_error_is_listed_once(cli, tmp_path):
    p = tmp_path / "t.patch"
    p.write_text("[parameters]\nk1 = 0.5\n[case a]\nk1 = 0.2\n[case b]\nk1 = 0.3\n"
                 "[case c]\nk1 = 0.4\n[elements]\nP001 pot in=+1 k=2\nP002 pot in=+1 k=k1\n"
                 "A001 sum in=P001, P002 label=[y/1]\n")
    rc, _, err = cli("check", p)
    assert rc == 2 and err.splitlines() == [
        f"{p}:10:18: pot P001 setting 2 is outside 0..1: divide the grouping by 10 and use a "
        "gain-10 input", "1 error"]


def test_an_ic_pot_out_of_range_gets_a_hint_that_applies(cli, patches_dir, tmp_path):
    """The IC input takes no gain, so "use a gain-10 input" cannot help; and the value
    that pushed it out of range came from --set."""
    rc, _, err = cli("run", patches_dir / "first_order_decay.patch", "--set", "V0=300",
                     "--out", tmp_path)
    assert rc == 2
    assert err.splitlines()[0].endswith(
        "pot P002 setting 3 is outside 0..1 (V0 from --set V0): an IC input takes no gain: "
        "rescale the variable so that its initial value is at most 1 MU")


def test_version(cli):
    import eai680

    rc, out, _ = cli("--version")
    assert rc == 0 and out == f"eai680 {eai680.__version__}\n" and eai680.__version__[0].isdigit()


_INTERRUPT_AT_NUMPY = """\
import builtins, sys
real = builtins.__import__
def imp(name, *a, **k):
    if name == "numpy" or name.startswith("numpy."):
        raise KeyboardInterrupt
    return real(name, *a, **k)
builtins.__import__ = imp
from eai680.tools.cli import main
sys.exit(main(["check", sys.argv[1]]))
"""


def test_ctrl_c_during_start_up_exits_130_silently(patches_dir):
    """A Ctrl-C while numpy loads printed a 19-line traceback."""
    p = subprocess.run([sys.executable, "-c", _INTERRUPT_AT_NUMPY,
                        str(patches_dir / "first_order_decay.patch")],
                       capture_output=True, text=True, timeout=60)
    assert (p.returncode, p.stdout, p.stderr) == (130, "", "")


_READY_THEN_CHECK = """\
import sys
from eai680.tools.cli import main
assert "numpy" not in sys.modules and "argparse" not in sys.modules
print("ready", flush=True)
sys.exit(main(["check", sys.argv[1]]))
"""


@pytest.mark.parametrize("delay", [0.01, 0.05, 0.1, 0.3])
def test_ctrl_c_at_any_moment_gives_no_traceback(patches_dir, delay):
    """SIGINT once the console script has imported its main (which imports nothing
    heavy: it prints "ready"): while the subcommands and numpy load, while the patch is
    checked, or after. Once main has returned, Python's own handler is back and a SIGINT
    ends the process the Unix way, killed by the signal (returncode -SIGINT, which a
    shell reports as 130, like our exit code)."""
    proc = subprocess.Popen([sys.executable, "-c", _READY_THEN_CHECK,
                             str(patches_dir / "copying_system.patch")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n"
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert err == "" and proc.returncode in (0, 130, -signal.SIGINT), (proc.returncode, err)


@pytest.mark.parametrize("data, reason", [
    (b"pot,setting\nP001,0.5\x00\n", "{p}: binary data, expected a CSV sheet"),
    (b"pot,setting\nP001,0.5\xff\n", "{p}:2: not UTF-8 text, expected a CSV sheet")])
def test_every_users_file_is_read_as_text_by_one_rule(cli, patches_dir, tmp_path, data, reason):
    """A sheet, a problem file, a run's trace.csv and a patch (BAD_PATCHES) that is binary or
    not UTF-8 get the same message, naming the line of a bad byte (files.read_text)."""
    sheet = tmp_path / "s.csv"
    sheet.write_bytes(data)
    rc, _, err = cli("pots", patches_dir / "first_order_decay.patch", "--verify", sheet)
    assert (rc, err) == (2, f"error: {reason.format(p=sheet)}\n")
    problem = tmp_path / "p.problem"
    problem.write_bytes(data)
    rc, _, err = cli("scale", problem)
    assert (rc, err) == (2, "error: " + reason.format(p=problem).replace(
        "a CSV sheet", "a text problem file") + "\n")
    run_dir = tmp_path / "run"
    assert cli("run", patches_dir / "first_order_decay.patch", "--out", run_dir)[0] == 0
    (run_dir / "trace.csv").write_bytes(data)
    rc, _, err = cli("draw", patches_dir / "first_order_decay.patch", "--run", run_dir,
                     "--out", tmp_path / "d.svg")
    assert (rc, err) == (2, "error: " + reason.format(p=run_dir / "trace.csv").replace(
        "a CSV sheet", "a trace.csv written by 'eai680 run'") + "\n")


def test_pots_verify_of_a_huge_sheet_says_it_is_too_large(cli, patches_dir, tmp_path):
    """A CSV over 2 MB was called 'not a CSV text file'."""
    sheet = tmp_path / "big.csv"
    sheet.write_text("pot,setting\n" + "P001,0.5000\n" * 200_000)
    rc, _, err = cli("pots", patches_dir / "first_order_decay.patch", "--verify", sheet)
    assert (rc, err) == (2, f"error: {sheet}: larger than 2000000 bytes, not a CSV sheet\n")


def test_ctrl_c_swallowed_by_a_callback_is_delivered_again(monkeypatch, capsys):
    """A SIGINT landing in a weakref callback (importlib's module lock has one) was only
    printed, "Exception ignored ... KeyboardInterrupt", and the command went on to exit 0
    (seen once in 400 interrupted start-ups). Now it is delivered to the main flow."""
    import signal
    import weakref

    from eai680.tools import cli as cli_mod

    class Thing:
        pass

    def swallowing(argv):
        thing = Thing()
        ref = weakref.ref(thing, lambda r: signal.raise_signal(signal.SIGINT))
        del thing               # the callback runs here; what it raises is only reported
        for _ in range(10_000_000):
            pass                # the re-delivered interrupt lands in this loop
        return 0 if ref is not None else 1

    monkeypatch.setattr(cli_mod, "_main", swallowing)
    assert cli_mod.main(["check"]) == cli_mod.EXIT_INTERRUPTED
    assert capsys.readouterr().err == ""


def test_start_up_stderr_is_dropped_when_a_ctrl_c_interrupts_it(capsys):
    """A C extension interrupted while it imports printed the interrupt's traceback
    itself (1 in 1,200 interrupted start-ups); start-up output is held, dropped when the
    start-up is interrupted and written out when it completes."""
    from eai680.tools import cli as cli_mod

    def interrupted():
        print("Traceback (most recent call last): ...", file=sys.stderr)
        raise KeyboardInterrupt

    def fine():
        print("a warning", file=sys.stderr)
        return "parser"

    with pytest.raises(KeyboardInterrupt):
        cli_mod._held_stderr(interrupted)
    assert capsys.readouterr().err == ""
    assert cli_mod._held_stderr(fine) == "parser"
    assert capsys.readouterr().err == "a warning\n"


def test_ctrl_c_while_the_handler_is_taken_away_exits_130(monkeypatch):
    """A SIGINT landing in main's finally, after the command ran and before Python's own
    handler is back, raised KeyboardInterrupt out of main: a traceback (the window is a
    few bytecodes; here the restoring call itself is interrupted)."""
    import signal as real

    from eai680.tools import cli as cli_mod

    class Signals:
        SIGINT = real.SIGINT
        calls = 0

        def signal(self, signum, handler):
            self.calls += 1
            if self.calls == 2:              # taking our handler away again
                raise KeyboardInterrupt
            return real.getsignal(signum)

    stub = Signals()
    monkeypatch.setattr(cli_mod, "signal", stub)
    monkeypatch.setattr(cli_mod, "_main", lambda argv: 0)
    assert cli_mod.main(["check"]) == cli_mod.EXIT_INTERRUPTED and stub.calls == 2


@pytest.mark.parametrize("wrapped", [
    ImportError('PyCapsule_Import could not import module "datetime"'),
    RuntimeError("Error calling __set_name__ on 'Field' instance 'names' in 'Expr'")])
def test_ctrl_c_turned_into_another_exception_still_exits_130(monkeypatch, wrapped):
    """A SIGINT does not always reach Python as KeyboardInterrupt: while numpy's C code
    imports datetime it becomes numpy's ImportError, inside a dataclass field's
    __set_name__ a RuntimeError caused by the interrupt. Both printed a traceback and exit
    1 (each seen once in CI, timing-dependent). The same exceptions with no Ctrl-C behind
    them are still raised."""
    import signal

    from eai680.tools import cli as cli_mod

    def interrupted(argv):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt as exc:
            raise wrapped from exc

    monkeypatch.setattr(cli_mod, "_main", interrupted)
    assert cli_mod.main(["check"]) == cli_mod.EXIT_INTERRUPTED

    def broken(argv):
        raise wrapped

    monkeypatch.setattr(cli_mod, "_main", broken)
    with pytest.raises(type(wrapped)):
        cli_mod.main(["check"])
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
