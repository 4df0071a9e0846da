"""Mutation testing of the core pure modules, each against its own tests (mutmut 3).

    .venv/bin/python tools/mutation.py                 # every module of TARGETS
    .venv/bin/python tools/mutation.py camera imaging  # some of them
    .venv/bin/python tools/mutation.py --out DIR       # default results/mutation
    .venv/bin/python tools/mutation.py depth --keep cache/mutation   # resumable

Each target runs in a scratch copy of the checkout (a git worktree of HEAD plus the
working tree's changes to the mutated module and its tests), so the checkout stays
clean: mutmut writes ``mutants/`` there. With ``--keep DIR`` that copy lives in
``DIR/<name>`` and stays: mutmut keeps each mutant's verdict in ``mutants/``, so
a run that is stopped (Ctrl-C, a session's end) goes on where it stopped when
the same command runs again, re-testing only the undecided mutants and those
of functions whose code changed since (the copy is brought up to the
checkout's code first). mutmut mutates the target's code (operators,
constants, arguments, return values), runs the tests that cover each mutated function
and counts the mutant killed when one fails. Per target it writes ``DIR/<name>.md``:
the counts, the kill rate (killed / mutants with a covering test), and every survivor
with its diff, for the write-up in ``DIR/README.md`` of why each is acceptable (an
equivalent mutant) or was killed since. Not part of CI: a documented command (on 2
cores from a minute per hundred mutants, camera's, to 11, metrics', whose tests score
whole trajectories: metrics' 2336 mutants take about four hours). Installs mutmut into the environment it
runs from if absent.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTMUT = "mutmut==3.10.0"

#: name -> (files to mutate, glob patterns; the tests that cover them)
TARGETS = {
    "camera": (["scenes/camera.py"], ["tests/scenes/test_camera.py", "tests/scenes/test_camera_contract.py",
                                      "tests/scenes/test_scenario.py"]),
    "imaging": (["simbench/imaging.py"], ["tests/simbench/test_imaging.py"]),
    "metrics": (["simbench/metrics.py"], ["tests/simbench/test_metrics.py",
                                          "tests/simbench/test_metrics_contract.py"]),
    "focus": (["estimators/focus/*.py"], ["tests/estimators/test_focus_*.py"]),
    "depth": (["estimators/depth/*.py"], ["tests/estimators/test_depth_gaussians.py",
                                          "tests/estimators/test_depth_global.py",
                                          "tests/estimators/test_depth_local.py",
                                          "tests/estimators/test_depth_side_cues.py",
                                          "tests/estimators/test_depth_focus_offset.py"]),
    "kalman": (["estimators/pose/kalman.py"], ["tests/estimators/test_pose_kalman.py",
                                               "tests/estimators/test_pose_kalman_contract.py"]),
}


def _mutmut(venv_python: str, *args, cwd: Path, check=True) -> str:
    r = subprocess.run([venv_python, "-m", "mutmut", *args], cwd=cwd, capture_output=True, text=True)
    if check and r.returncode not in (0, 1):
        raise RuntimeError(f"mutmut {' '.join(args)} failed ({r.returncode}): {r.stderr[-1500:]}")
    return r.stdout


def _scratch(tmp: Path, work: Path | None = None) -> Path:
    """A worktree of HEAD with the working tree's uncommitted changes and new files (at
    ``work``, default ``tmp/work``; an existing worktree there is reset to HEAD first, its
    untracked ``mutants/`` kept)."""
    work = work or tmp / "work"
    if (work / ".git").exists():
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        subprocess.run(["git", "reset", "-q", "--hard", head], cwd=work, check=True)
    else:
        work.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(work), "HEAD"], cwd=ROOT, check=True)
    diff = subprocess.run(["git", "diff", "HEAD", "--binary"], cwd=ROOT, capture_output=True, check=True).stdout
    if diff:
        subprocess.run(["git", "apply", "--whitespace=nowarn"], cwd=work, input=diff, check=True)
    new = subprocess.run(["git", "ls-files", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split()
    for rel in new:
        if rel.endswith(".py"):
            (work / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, work / rel)
    return work


def run_target(name: str, out: Path, python: str, keep: Path | None = None) -> dict:
    files, patterns = TARGETS[name]
    # pytest takes paths, not patterns: the test files expanded here
    tests = sorted({str(p.relative_to(ROOT)) for pat in patterns for p in ROOT.glob(pat)})
    if not tests:
        raise RuntimeError(f"{name}: no test file matches {patterns}")
    tmp = Path(tempfile.mkdtemp(prefix=f"mutation-{name}-"))
    try:
        work = _scratch(tmp, None if keep is None else keep.resolve() / name)
        cfg = ("\n[tool.mutmut]\n"
               'source_paths = ["scenes", "simbench", "estimators"]\n'
               f"only_mutate = {json.dumps(files)}\n"
               f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n"
               'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-m", "not slow"]\n')
        with open(work / "pyproject.toml", "a") as fh:
            fh.write(cfg)
        _mutmut(python, "run", "--max-children", "2", cwd=work)
        _mutmut(python, "export-cicd-stats", cwd=work)
        stats = json.loads((work / "mutants" / "mutmut-cicd-stats.json").read_text())
        listing = _mutmut(python, "results", "--all", "true", cwd=work, check=False)
        rows = [ln.strip().rsplit(": ", 1) for ln in listing.splitlines() if ": " in ln]
        survivors = [m for m, status in rows if status.strip() == "survived"]
        diffs = {m: _mutmut(python, "show", m, cwd=work, check=False) for m in survivors}
    finally:
        if keep is None:
            subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "work")], cwd=ROOT)
        shutil.rmtree(tmp, ignore_errors=True)
    covered = stats["total"] - stats["no_tests"] - stats["skipped"]
    if stats["total"] and not (stats["killed"] or stats["survived"]):
        raise RuntimeError(f"{name}: no mutant was run (do the tests {tests} pass?)")
    stats["kill_rate"] = stats["killed"] / covered if covered else None
    _write(out / f"{name}.md", name, files, tests, stats, diffs)
    return stats


def _changed_lines(diff: str) -> str:
    """The removed and added lines of a mutant's diff, one per line."""
    keep = [ln for ln in diff.splitlines() if re.match(r"^[-+](?![-+]{2})", ln)]
    return "\n".join(keep)


def _write(path: Path, name, files, tests, stats, diffs) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rate = stats["kill_rate"]
    lines = [f"# Mutation testing: `{name}`", "",
             f"Generated by `tools/mutation.py {name}` ({MUTMUT}). Mutated: "
             f"{', '.join(f'`{f}`' for f in files)}; tests: {', '.join(f'`{t}`' for t in tests)} "
             "(the default suite's part of them).", "",
             "| mutants | killed | survived | no covering test | timeout | kill rate (of covered) |",
             "|---:|---:|---:|---:|---:|---:|",
             f"| {stats['total']} | {stats['killed']} | {stats['survived']} | {stats['no_tests']} | "
             f"{stats['timeout']} | {'n/a' if rate is None else f'{100 * rate:.1f} %'} |", "",
             "## Survivors", ""]
    for m, d in diffs.items():
        lines += [f"### `{m}`", "", "```diff", _changed_lines(d), "```", ""]
    if not diffs:
        lines.append("None.")
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("targets", nargs="*", help=f"of {', '.join(TARGETS)} (default: all)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "mutation",
                   help="where the reports go (default: results/mutation)")
    p.add_argument("--keep", type=Path, default=None,
                   help="keep each target's copy in KEEP/<target> and resume a stopped run there "
                        "(default: a scratch copy, removed after)")
    a = p.parse_args(argv)
    bad = [t for t in a.targets if t not in TARGETS]
    if bad:
        p.error(f"unknown target(s) {', '.join(bad)}; known: {', '.join(TARGETS)}")
    python = sys.executable
    if subprocess.run([python, "-m", "mutmut", "--version"], capture_output=True).returncode:
        subprocess.run([python, "-m", "pip", "install", "-q", MUTMUT], check=True)
    summary = {}
    for t in a.targets or list(TARGETS):
        summary[t] = run_target(t, a.out, python, a.keep)
        s = summary[t]
        print(f"{t}: {s['killed']} of {s['total'] - s['no_tests']} covered mutants killed "
              f"({100 * (s['kill_rate'] or 0):.1f} %), {s['survived']} survived, "
              f"{s['no_tests']} without a covering test")
    return 0


if __name__ == "__main__":
    sys.exit(main())
