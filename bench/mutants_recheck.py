"""Re-check mutmut 3.8.1's mutants one by one against named tests (docs/mutation-testing.md).

Run from a mutmut state directory (``mutants/recording``, …: the copy ``make mutate-*`` makes):

- ``generate``: mutmut's own steps of ``mutmut run`` up to its mutant generation (copy the tree
  to ``mutants/``, measure the covered lines under the selection, write the mutants); no stats
  run, no mutant run.
- ``list [GLOB …]``: the mutants' names, from mutmut's ``.meta`` files.
- ``check [--timeout S] [--out FILE] NAME|GLOB|@FILE … -- PYTEST-ARGS``: one child per
  mutant, forked from a process that collected the tests and ran none, ``MUTANT_UNDER_TEST``
  set as mutmut sets it, ``pytest -x --tb=no -p no:xdist``, in the order of the names and
  globs given (a list of functions, smallest first). The first child runs the real code
  and must pass. A child still running after ``--timeout`` seconds is killed and counted as
  killed. One line per mutant: ``name  killed|survived|timeout  exit-code  seconds``; the
  mutants ``--out`` already holds are skipped (a loop stopped half way resumes).

mutmut must be importable (``PYTHONPATH``): the mutated files import its trampoline.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import signal
import sys
import time
from pathlib import Path


def generate() -> None:
    """Write the mutants as ``mutmut run`` does before its first test run."""
    from mutmut.__main__ import create_mutants, store_lines_covered_by_tests
    from mutmut.mutation.trampoline import set_mutant_under_test
    from mutmut.utils.file_utils import copy_also_copy_files, copy_src_dir, setup_source_paths

    set_mutant_under_test("mutant_generation")
    Path("mutants").mkdir(exist_ok=True)
    copy_src_dir()
    copy_also_copy_files()
    setup_source_paths()
    store_lines_covered_by_tests()
    print(create_mutants(1))


def mutant_names(patterns: list[str]) -> list[str]:
    """Names of the generated mutants matching any of ``patterns`` (all without).

    In the order of the patterns (a pattern's matches in mutmut's order), so that a list of
    functions, smallest first, runs in that order.
    """
    names: list[str] = []
    for meta in sorted(Path("mutants").rglob("*.py.meta")):
        names.extend(json.loads(meta.read_text())["exit_code_by_key"])
    if not patterns:
        return names
    ordered: dict[str, None] = {}
    for pattern in patterns:
        ordered.update((n, None) for n in names if n not in ordered and fnmatch.fnmatch(n, pattern))
    return list(ordered)


def _run_child(name: str, tests: list[str]) -> int:
    import pytest

    os.environ["MUTANT_UNDER_TEST"] = name
    # the trampoline's process-local copy as well (mutmut's set_mutant_under_test)
    from mutmut.mutation.trampoline import set_mutant_under_test

    set_mutant_under_test(name)
    return int(pytest.main(["--rootdir=.", "-x", "--tb=no", "-q", "-p", "no:xdist",
                            "-p", "no:cacheprovider", "-p", "no:randomly", *tests]))


def _wait(pid: int, timeout_s: float) -> int | None:
    """Exit code of child ``pid``, or None after killing it at ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return None
        time.sleep(0.01)


def check(names: list[str], tests: list[str], timeout_s: float, out: Path | None) -> int:
    """Run each mutant in a forked child; return the number of survivors."""
    import pytest

    os.chdir("mutants")
    sys.path.insert(0, os.getcwd())
    os.environ["MUTANT_UNDER_TEST"] = ""
    # Collect (imports the tests and the mutated package) once; every child inherits it.
    if pytest.main(["--rootdir=.", "--collect-only", "-qq", "-p", "no:xdist",
                    "-p", "no:cacheprovider", *tests]) != 0:
        raise SystemExit("collection failed")
    sink = out.open("a") if out else sys.stdout
    survivors = 0
    for name in ["", *names]:
        start = time.monotonic()
        sys.stdout.flush()
        pid = os.fork()
        if pid == 0:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            os._exit(_run_child(name, tests))
        code = _wait(pid, timeout_s)
        seconds = time.monotonic() - start
        if name == "":
            if code != 0:
                raise SystemExit(f"the real code fails these tests (exit {code})")
            print(f"real code passes in {seconds:.1f} s", file=sys.stderr)
            continue
        verdict = "timeout" if code is None else "survived" if code == 0 else "killed"
        survivors += verdict == "survived"
        print(f"{name}\t{verdict}\t{code}\t{seconds:.2f}", file=sink, flush=True)
    return survivors


def main() -> None:
    """Parse the command line (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("generate")
    listing = sub.add_parser("list")
    listing.add_argument("patterns", nargs="*")
    run = sub.add_parser("check")
    run.add_argument("--timeout", type=float, default=60.0, help="seconds a mutant may run")
    run.add_argument("--out", type=Path, help="append the verdicts to this file")
    run.add_argument("mutants", nargs="+", help="names, globs, or @FILE of names")
    argv = sys.argv[1:]
    tests = argv[argv.index("--") + 1:] if "--" in argv else []
    args = parser.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    if args.command == "generate":
        generate()
    elif args.command == "list":
        print("\n".join(mutant_names(args.patterns)))
    else:
        patterns: list[str] = []
        for item in args.mutants:
            patterns += Path(item[1:]).read_text().split() if item.startswith("@") else [item]
        out = args.out.resolve() if args.out else None
        done = {line.split("\t")[0] for line in out.read_text().splitlines()} \
            if out and out.exists() else set()
        names = [name for name in mutant_names(patterns) if name not in done]
        if not tests:
            parser.error("check: the tests to run follow a --")
        survivors = check(names, tests, args.timeout, out)
        print(f"{len(names)} mutants, {survivors} survived", file=sys.stderr)


if __name__ == "__main__":
    main()
