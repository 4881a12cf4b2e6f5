"""The catalogue of deliberate bugs stays usable: every mutant applies, even after a move."""
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import mutants  # noqa: E402


@pytest.mark.parametrize("mutant", mutants.MUTANTS, ids=lambda mutant: mutant.name)
def test_every_mutant_applies_to_the_tree(mutant):
    form = mutants.applied_to(mutant)
    assert form is not None, f"{mutant.name}: no form's old text occurs once; update it"
    path, old, new = form
    if path.endswith(".py"):  # a stale indent applies as a SyntaxError, which no test would catch
        source = (mutants.ROOT / path).read_text()
        compile(source.replace(old, new, 1), path, "exec")


def test_mutant_names_are_unique():
    names = [mutant.name for mutant in mutants.MUTANTS]
    assert len(names) == len(set(names))


def test_a_mutant_follows_its_text_to_the_module_it_moved_to(tmp_path):
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "old.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "new.py").write_text("y = compute(2)\n")
    (tmp_path / "pkg" / "other.py").write_text("z = 3\n")
    moved = mutants.Mutant("m", "bug", (("pkg/old.py", "compute(2)", "compute(3)"),), ())
    assert mutants.applied_to(moved, tmp_path) == ("pkg/new.py", "compute(2)", "compute(3)")
    (tmp_path / "pkg" / "other.py").write_text("w = compute(2)\n")
    assert mutants.applied_to(moved, tmp_path) is None, "text in two files: ambiguous, so stale"


def test_a_mutant_prefers_its_own_file():
    here = mutants.Mutant("m", "bug", (("tests/mutants.py", "def applied_to(", "def applied_to_("),), ())
    assert mutants.applied_to(here) == ("tests/mutants.py", "def applied_to(", "def applied_to_(")


def test_a_mutant_whose_text_is_gone_is_reported_stale_from_its_scratch_copy():
    # the scratch copy has no .git: the search beyond the mutant's own file must not ask git
    nowhere = "text found in " + "no file of the tree"  # split, or this file would hold it
    gone = mutants.Mutant("m", "bug", (("workers/tasks.py", nowhere, "x"),), ())
    assert mutants.run(gone, ["tests/test_mutants_apply.py::test_mutant_names_are_unique"],
                       verbose=False) == ("stale", "")
