"""Deliberate bugs the test suite must catch (not collected by pytest).

Each mutant is one textual replacement in one source file, given in one or more forms
(path, old text, new text) so that it survives a refactoring such as the split of
workers/monte_carlo.py into a package: the first form whose old text occurs exactly once
in its file is applied. The runner copies the
working tree to a scratch folder, applies the mutant there (the checkout is never
touched), runs the named test files against the copy (PYTHONPATH points at it, so the
processes the tests start use it too), and reports whether a test failed (caught) or
the suite passed (survived).

    python tests/mutants.py                      # every mutant, against its catching tests
    python tests/mutants.py edge_mass_one_pass   # one mutant
    python tests/mutants.py --tests tests/test_value_iteration.py ...   # other test files
    python tests/mutants.py --list

Exit status: 0 when every mutant run was caught, 1 when one survived, 2 when one no
longer applies (its source line changed: update the mutant).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    bug: str
    forms: tuple
    """(path, old, new), tried in order."""
    tests: tuple


MUTANTS = (
    Mutant(
        "closed_loop_regulation_without_1_minus_delta",
        "closed_loop's regulation sums e'We at every step, sends included",
        (("workers/monte_carlo.py",
          "regulation += np.where(delta, 0.0, _quadratic(e, weight))",
          "regulation += _quadratic(e, weight)"),
         ("workers/monte_carlo/loop.py",
          "regulation += np.where(delta, 0.0, quadratic_form)",
          "regulation += quadratic_form")),
        ("tests/test_cost_split_direct.py",),
    ),
    Mutant(
        "edge_mass_one_pass",
        "edge_mass from one step of the stationary chain instead of its fixed point",
        (("workers/value_iteration.py",
          "stationary_out_mass(self.send, iterations=2 * self.iterations + 50,",
          "stationary_out_mass(self.send, iterations=1,"),),
        ("tests/test_edge_mass_simulated.py",),
    ),
    Mutant(
        "psi_opt_without_base",
        "the dataset's Psi_opt is J_opt, without base",
        (("workers/tasks.py", '"Psi_opt": base + solution.J', '"Psi_opt": solution.J'),),
        ("tests/test_dataset_meaning.py",),
    ),
    Mutant(
        "cl_psi_se_holds_the_std",
        "the dataset's cl_psi_se is the standard deviation over trials",
        (("workers/tasks.py",
          'loop_fields["cl_psi_se"][p] = loop.psi, loop.psi_se',
          'loop_fields["cl_psi_se"][p] = loop.psi, loop.psi_std'),),
        ("tests/test_dataset_meaning.py",),
    ),
    Mutant(
        "run_loads_dask_before_validating",
        "`voi-sweep run` imports the coordinator (Dask, xarray, zarr) before it reads the sweep file",
        (("service/cli.py",
          "    settings = _settings()\n    spec = _load(args.spec)\n    # only a valid file loads",
          "    from service.coordinator import run\n    settings = _settings()\n    spec = _load(args.spec)\n"
          "    # only a valid file loads"),),
        ("tests/test_sweep.py::test_cli_refuses_a_bad_sweep_file_with_one_line_naming_the_field_before_loading_dask",),
    ),
    Mutant(
        "refusal_imports_fastapi_and_httpx",
        "main() imports service.errors and service.client to classify an error, loading FastAPI and httpx",
        (("service/cli.py", "    loaded = sys.modules.get(module)\n", "    loaded = __import__(module, fromlist=['_'])\n"),),
        ("tests/test_sweep.py::test_cli_refuses_a_bad_sweep_file_with_one_line_naming_the_field_before_loading_dask",),
    ),
)


def scratch_copy(destination: Path) -> None:
    """The working tree's tracked and untracked (not ignored) files, copied."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout.decode().split("\0")
    for name in filter(None, listed):
        source = ROOT / name
        if source.is_file():
            target = destination / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def run(mutant: Mutant, tests, verbose: bool) -> tuple[str, str]:
    """('caught' or 'survived', the failing test), or ('stale', '') when it no longer applies."""
    with tempfile.TemporaryDirectory(prefix="voi-mutant-") as folder:
        scratch = Path(folder)
        scratch_copy(scratch)
        for path, old, new in mutant.forms:
            source = scratch / path
            if source.is_file() and source.read_text().count(old) == 1:
                source.write_text(source.read_text().replace(old, new))
                break
        else:
            return "stale", ""
        env = {**os.environ, "PYTHONPATH": str(scratch)}
        # -n 0: in one process (pytest-xdist reports a stop at the first failure, -x, as
        # an interruption, exit 2, not as a failure)
        command = [sys.executable, "-m", "pytest", "-x", "-q", "-rf", "-p", "no:cacheprovider", "-n", "0",
                   *tests]
        result = subprocess.run(command, cwd=scratch, env=env, capture_output=not verbose, text=True)
    if result.returncode not in (0, 1):
        tail = "" if verbose else (result.stdout or "")[-2000:] + (result.stderr or "")[-2000:]
        raise SystemExit(f"pytest could not run (exit {result.returncode}):\n{tail}")
    failed = [line.split()[1] for line in (result.stdout or "").splitlines() if line.startswith("FAILED ")]
    return ("caught" if result.returncode == 1 else "survived"), (failed[0] if failed else "")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="mutants to run (default: all)")
    parser.add_argument("--tests", nargs="+", help="test files to run instead of each mutant's own")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--verbose", action="store_true", help="show pytest's output")
    arguments = parser.parse_args(argv)
    if arguments.list:
        for mutant in MUTANTS:
            paths = " or ".join(form[0] for form in mutant.forms)
            print(f"{mutant.name}: {mutant.bug} ({paths}; {' '.join(mutant.tests)})")
        return 0
    known = {mutant.name: mutant for mutant in MUTANTS}
    unknown = [name for name in arguments.names if name not in known]
    if unknown:
        parser.error(f"unknown mutant(s): {', '.join(unknown)}; see --list")
    chosen = [known[name] for name in arguments.names] or list(MUTANTS)
    worst = 0
    for mutant in chosen:
        tests = arguments.tests or mutant.tests
        started = time.perf_counter()
        verdict, failed = run(mutant, tests, arguments.verbose)
        where = f"by {failed}" if failed else " ".join(tests)
        print(f"{verdict:8s} {mutant.name}  ({time.perf_counter() - started:.0f} s; {where})", flush=True)
        worst = max(worst, {"caught": 0, "survived": 1, "stale": 2}[verdict])
    return worst


if __name__ == "__main__":
    sys.exit(main())
