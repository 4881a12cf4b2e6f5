"""The README and the docs site, checked against the tree and the code they describe.

* ``mkdocs build --strict`` builds docs/ (a broken link or anchor fails it);
* no tracked file points outside the repository, and every ``.md`` file a tracked file
  names exists in the tree; every "docs/model.md section N" names one of its sections;
* the README's commands are the ones that work: the two commands first, the test command
  the one ``.ci/run`` runs, every ``voi-sweep`` line parsed by the CLI's own parser (and
  every flag of the docs' synopses known to it), and its library example executed.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from service.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
PAGES = sorted((ROOT / "docs").glob("*.md"))

INSTALL_AND_RUN = ("python3 -m venv .venv && . .venv/bin/activate && pip install -e . && "
                   "voi-sweep run examples/paper.json")
INSTALL_AND_TEST = ("python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]' && "
                    "python -m pytest")
OUTSIDE = "../" + "shared"  # spelled apart, so that this file does not name it
MD_NAME = re.compile(r"(?<![\w./-])([\w./-]*[\w-]\.md)\b")
MODEL_SECTION = re.compile(r"docs/model\.md\s+sections?\s+(\d+)(?:\s*(?:-|and|to)\s*(\d+))?")


def tracked_files() -> list[Path]:
    """The tree's text files: tracked, or new and not ignored (every file but the
    build's and the environment's when git is absent)."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                                cwd=ROOT, capture_output=True, check=True).stdout.decode().split("\0")
        paths = [ROOT / name for name in listed if name]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv", "site", "__pycache__", ".pytest_cache", "voi_sweep.egg-info"}
        paths = [path for path in ROOT.rglob("*") if not skip & set(path.relative_to(ROOT).parts)]
    texts = []
    for path in paths:
        if path.is_file():
            try:
                path.read_text()
            except UnicodeDecodeError:
                continue
            texts.append(path)
    return texts


def code_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def command_lines(text: str) -> list[str]:
    """Every line of a page's code (fenced blocks, and lines indented by four spaces or
    more) that runs ``voi-sweep``, continuation lines joined."""
    code, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif fenced or line.startswith("    "):
            code.append(line)
    lines = []
    for line in re.sub(r"\\\n\s*", " ", "\n".join(code)).splitlines():
        stripped = line.strip()
        if re.match(r"^(\S+=\S+\s+)*voi-sweep\s", stripped) or "&& voi-sweep " in stripped:
            lines.append(stripped)
    return lines


def voi_sweep_arguments(line: str) -> list[str]:
    """The arguments after ``voi-sweep`` on a shell line, comments dropped, up to the
    first operator."""
    words = shlex.split(line, comments=True)
    start = len(words) - 1 - words[::-1].index("voi-sweep")
    arguments = []
    for word in words[start + 1:]:
        if word in {"&&", "||", "|", ";", "&"}:
            break
        arguments.append(word)
    return arguments


def parse(arguments: list[str]) -> argparse.Namespace:
    """The CLI's parser on ``arguments``; its complaint as the failure, not an exit."""
    errors = io.StringIO()
    try:
        with contextlib.redirect_stderr(errors):
            return build_parser().parse_args(arguments)
    except SystemExit:
        pytest.fail(f"voi-sweep {' '.join(arguments)}: {errors.getvalue().strip()}")


def subcommand_options() -> dict[str, set[str]]:
    parser = build_parser()
    (commands,) = [action for action in parser._actions if isinstance(action, argparse._SubParsersAction)]
    return {name: {option for action in sub._actions for option in action.option_strings}
            for name, sub in commands.choices.items()}


def test_mkdocs_builds_the_docs_strictly(tmp_path):
    """A broken link, a missing anchor or a page left out of the nav fails the build."""
    built = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert built.returncode == 0, built.stdout + built.stderr
    assert (tmp_path / "site" / "model" / "index.html").is_file()
    # J* twice in a paragraph would be emphasis: the pages escape it (J\*) outside code
    emphasised = [str(page.relative_to(tmp_path)) for page in (tmp_path / "site").rglob("*.html")
                  if "<em>" in page.read_text()]
    assert emphasised == []


def test_no_tracked_file_points_outside_the_repository():
    named = [str(path.relative_to(ROOT)) for path in tracked_files() if OUTSIDE in path.read_text()]
    assert named == []


def test_every_md_file_a_tracked_file_names_exists():
    """A name resolves from the root or from the naming file's folder (a link in docs/);
    mkdocs.yml's nav names pages of docs/."""
    tree = {path.relative_to(ROOT).as_posix() for path in tracked_files()}
    missing = []
    for path in tracked_files():
        here = Path("docs") if path.name == "mkdocs.yml" else path.parent.relative_to(ROOT)
        for name in MD_NAME.findall(path.read_text()):
            candidates = {Path(name).as_posix(), os.path.normpath(here / name)}
            if not candidates & tree:
                missing.append(f"{path.relative_to(ROOT)}: {name}")
    assert missing == []


def test_model_sections_cited_in_the_tree_are_headings_of_docs_model():
    headings = {int(number) for number in
                re.findall(r"^## (\d+)\. ", (ROOT / "docs/model.md").read_text(), flags=re.M)}
    assert headings == set(range(1, 13))
    cited = {}
    for path in tracked_files():
        for first, last in MODEL_SECTION.findall(path.read_text()):
            for number in range(int(first), int(last or first) + 1):
                cited.setdefault(number, str(path.relative_to(ROOT)))
    assert cited, "no file cites docs/model.md by section"
    assert {number: where for number, where in cited.items() if number not in headings} == {}


def test_every_pointer_to_a_docs_heading_names_a_heading_of_that_page():
    """A pointer such as ``docs/accuracy.md, "Grid spacing"`` (a constant's docstring)
    names a heading of that page."""
    pointers = []
    for path in tracked_files():
        if path.suffix != ".py" or path == Path(__file__).resolve():
            continue
        for page, heading in re.findall(r'docs/([\w-]+\.md),\s+"([^"]+)"', path.read_text()):
            text = (ROOT / "docs" / page).read_text() if (ROOT / "docs" / page).is_file() else ""
            if not re.search(rf"^#+ {re.escape(heading)}$", text, flags=re.M):
                pointers.append(f"{path.relative_to(ROOT)}: docs/{page}, {heading!r}")
    assert pointers == []
    assert any("value_iteration" in path.as_posix() for path in tracked_files()
               if path.suffix == ".py" and 'docs/accuracy.md, "' in path.read_text())


def test_the_readme_has_the_two_commands_first_and_ci_runs_its_test_command():
    first_code = [line.strip() for line in README.splitlines() if line.startswith("    ")][:2]
    assert first_code == [INSTALL_AND_RUN, INSTALL_AND_TEST]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install -e '.[test]'" in ci and re.search(r"^python -m pytest$", ci, flags=re.M)
    assert "python3 -m venv .venv" in ci and ". .venv/bin/activate" in ci


def test_every_voi_sweep_line_of_the_readme_and_the_docs_parses_with_the_cli():
    lines = {page.name: command_lines(page.read_text()) for page in PAGES}
    lines["README.md"] = command_lines(README)
    assert len(lines["README.md"]) >= 7
    options = subcommand_options()
    for where, found in lines.items():
        for line in found:
            arguments = voi_sweep_arguments(line)
            if any("[" in word for word in arguments):
                # a synopsis: each flag it shows is one its subcommand takes
                unknown = [flag for flag in re.findall(r"--[a-z-]+", line)
                           if flag not in options[arguments[0]]]
                assert unknown == [], f"{where}: {line}"
                continue
            namespace = parse(arguments)
            spec = getattr(namespace, "spec", None)
            if spec is not None and spec != "SPEC.json":
                assert (ROOT / spec).is_file(), f"{where}: {line}"


def test_the_readmes_python_blocks_compile_and_its_library_example_runs(capsys):
    blocks = code_blocks(README, "python")
    for block in blocks:
        compile(block, "README.md", "exec")
    (library,) = [block for block in blocks if "workers.value_iteration" in block]
    exec(compile(library, "README.md", "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out.split()
    J = float(printed[0])
    assert 0.33 < J < 0.334  # J* of the paper's example at theta = 1 (docs/accuracy.md)


USER_PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *PAGES]
INTERNAL = ("farm-" + "bench", "previous " + "main", "previous " + "stop", "this " + "stop's")


def test_the_user_pages_name_no_internal_tool_or_checkpoint():
    """The README, the changelog and the docs speak to users: no command they lack, no
    checkpoint of the team's ("the previous main")."""
    named = [f"{page.relative_to(ROOT)}: {word}" for page in USER_PAGES
             for word in INTERNAL if word in page.read_text().lower()]
    assert named == []
    placeholders = [f"{page.relative_to(ROOT)}: {line}" for page in USER_PAGES
                    for line in page.read_text().splitlines() if re.fullmatch(r"[A-Z][A-Z_]{3,}", line.strip())]
    assert placeholders == [], "a placeholder left for a figure"


def test_every_script_and_test_file_the_user_pages_name_exists_with_its_flags():
    """``python benchmarks/X.py --flag`` names a script that exists and takes that flag;
    every ``tests/...py`` named exists."""
    faults = []
    for page in USER_PAGES:
        text = page.read_text()
        for path in set(re.findall(r"\b((?:benchmarks|tests)/[\w/]+\.py)\b", text)):
            if not (ROOT / path).is_file():
                faults.append(f"{page.name}: {path}")
        for script, flags in re.findall(r"python (benchmarks/\w+\.py)((?:[ \t]+--?[\w-]+(?:[ \t]+[\w./]+)*)*)", text):
            source = (ROOT / script).read_text() if (ROOT / script).is_file() else ""
            faults += [f"{page.name}: {script} {flag}" for flag in re.findall(r"--[\w-]+", flags)
                       if f'"{flag}"' not in source]
    assert faults == []


def _documented_default(text: str):
    """A default as the configuration page writes it: a number (``1,000,000``, ``10^11``,
    ``256 MiB``), or the text itself."""
    text = text.replace("`", "").strip()
    if match := re.fullmatch(r"([\d,]+)\s*(KiB|MiB|GiB)?", text):
        scale = {None: 1, "KiB": 2**10, "MiB": 2**20, "GiB": 2**30}[match.group(2)]
        return int(match.group(1).replace(",", "")) * scale
    if match := re.fullmatch(r"(\d+)\^(\d+)", text):
        return int(match.group(1)) ** int(match.group(2))
    return text.removeprefix("./")


def _configuration_rows() -> dict[str, list[str]]:
    rows = {}
    for line in (ROOT / "docs/configuration.md").read_text().splitlines():
        if match := re.match(r"^\| `((?:VOI_SWEEP|DASK)_[A-Z_]+)` \|(.*)\|$", line):
            rows[match.group(1)] = [cell.strip() for cell in match.group(2).split("|")]
    return rows


def test_the_configuration_page_lists_every_setting_with_its_default_and_flags():
    from service.config import Settings

    rows = _configuration_rows()
    expected = {}
    for name, field in Settings.model_fields.items():
        variable = "DASK_SCHEDULER_ADDRESS" if name == "scheduler" else f"VOI_SWEEP_{name.upper()}"
        expected[variable] = field.default
    assert set(rows) == set(expected)
    wrong = {}
    for variable, default in expected.items():
        documented = _documented_default(rows[variable][-1])
        if default in (None, []):
            ok = isinstance(documented, str) and not documented[:1].isdigit()
        elif isinstance(default, (int, float)):
            ok = documented == default
        else:
            ok = documented == str(default)
        if not ok:
            wrong[variable] = (rows[variable][-1], default)
    assert wrong == {}
    options = subcommand_options()
    everywhere = set().union(*options.values())
    unknown = []
    for variable, cells in rows.items():
        if len(cells) < 3:  # the limits' table has no flag column
            continue
        for mention in re.findall(r"`([^`]*)`", cells[0]):
            words = mention.split()
            known = options.get(words[0], set()) if len(words) == 2 else everywhere
            if words[-1] not in known:
                unknown.append(f"{variable}: {mention}")
    assert unknown == []


def test_the_method_pages_grid_table_is_the_solvers_rules():
    from workers import value_iteration as vi

    rows = re.findall(r"^\| (\d) \| ([\d.]+) \| ([\d.]+) \| (\d+)x \| ([\d,]+) \|$",
                      (ROOT / "docs/method.md").read_text(), flags=re.M)
    documented = {int(d): (float(spacing), float(resolve), int(refine), int(points.replace(",", "")))
                  for d, spacing, resolve, refine, points in rows}
    rules = {d: (vi.AUTO_SPACING[d], vi.RESOLVE[d], vi.MAX_REFINEMENT[d], vi.MAX_POINTS[d])
             for d in range(1, vi.MAX_REACHABLE_DIM + 1)}
    assert documented == rules


def test_the_dataset_page_lists_every_variable_of_the_store():
    from storage import names

    text = (ROOT / "docs/dataset.md").read_text()
    listed = set()
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith(("| variable", "|---")):
            listed |= set(re.findall(r"[A-Za-z_][\w]*", line.split("|")[1]))
    listed.discard("grid_e0")  # grid_e0 .. grid_e{n-1}: the grid coordinates
    assert listed == names.VARIABLES - {names.CHANNEL_DONE}
    assert f"`{names.CHANNEL_DONE}`" in text


def test_the_service_pages_rest_table_is_the_apis_routes_and_its_figures_the_kinds(tmp_path):
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings
    from service.figures import KINDS

    app = create_app(Settings(data=str(tmp_path), allowed_hosts=["testserver"]))
    served = {f"{method.upper()} {re.sub(r'{sweep_id}', '{id}', path)}"
              for path, operations in TestClient(app).get("/openapi.json").json()["paths"].items()
              for method in operations}
    text = (ROOT / "docs/service.md").read_text()
    documented = set(re.findall(r"^\| `((?:GET|POST|DELETE|PUT|PATCH) /[^`]*)` \|", text, flags=re.M))
    assert documented - {"GET /"} == served
    # every URL of the README's and the docs' examples is one of those routes
    templates = [re.compile("^" + re.sub(r"\\{\w+\\}", "[^/]+", re.escape(route.split(" ", 1)[1])) + "$")
                 for route in served | {"GET /docs", "GET /sweeps/{id}/zarr"}]
    unknown = []
    for page in [ROOT / "README.md", *PAGES]:
        for path in re.findall(r"(?:localhost|127\.0\.0\.1):8000(/[^\s'\"`)?]*)", page.read_text()):
            path = path.rstrip(".").replace("<id>", "ID")
            if not any(template.match(path) for template in templates):
                unknown.append(f"{page.name}: {path}")
    assert unknown == []
    kinds = re.findall(r"^\| `(\w+)` \| .* \| .* \|$", text.split("## The figures", 1)[1].split("\n## ", 1)[0],
                       flags=re.M)
    assert kinds == list(KINDS)


def test_the_import_directions_are_the_development_pages():
    """service imports storage and workers; storage neither; of workers only tasks imports
    storage, and only storage.names."""
    import ast

    def imports(path: Path) -> set[str]:
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
        return names

    upward = []
    for package, forbidden in (("storage", ("service", "workers")), ("workers", ("service", "storage"))):
        for path in (ROOT / package).rglob("*.py"):
            for name in imports(path):
                if name.split(".")[0] in forbidden and not (
                        path.relative_to(ROOT).as_posix() == "workers/tasks.py" and name == "storage.names"):
                    upward.append(f"{path.relative_to(ROOT)}: {name}")
    assert upward == []
    assert "only the units of work (tasks) import storage" in (ROOT / "docs/development.md").read_text()


def test_the_value_iteration_package_imports_down_in_rooms_under_700_lines():
    """Each module of workers/value_iteration imports only those listed above it in the
    package's docstring (no circles), and none is over 700 lines."""
    import ast

    import workers.value_iteration as package

    order = re.findall(r"^- ``(\w+)``:", package.__doc__, flags=re.M)
    folder = ROOT / "workers" / "value_iteration"
    assert sorted(order) == sorted(path.stem for path in folder.glob("*.py") if path.stem != "__init__")
    upward = []
    for rank, name in enumerate(order):
        text = (folder / f"{name}.py").read_text()
        assert len(text.splitlines()) <= 700, name
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("workers.value_iteration"):
                imported = node.module.removeprefix("workers.value_iteration").lstrip(".")
                if not imported or order.index(imported) >= rank:
                    upward.append(f"{name}: {node.module}")
    assert upward == []


def test_the_sweep_file_pages_fields_are_the_documents_with_their_defaults():
    from service.sweepfile.document import MonteCarloSpec, SweepSpec, ValueIterationSpec

    sections = {"value_iteration": ValueIterationSpec, "monte_carlo": MonteCarloSpec}
    text = (ROOT / "docs/sweep-file.md").read_text()
    table = text.split("## The fields", 1)[1].split("\n## ", 1)[0]
    documented, wrong = set(), {}
    for names, _, default in re.findall(r"^\| (`[^|]*`) \| (.*) \| (.*) \|$", table, flags=re.M):
        names = re.findall(r"`([\w.]+)`", names)
        prefix = names[0].rpartition(".")[0]
        names = [name if "." in name or not prefix else f"{prefix}.{name}" for name in names]
        defaults = [part.strip() for part in default.split(",")] if len(names) > 1 else [default.strip()]
        for name, text_default in zip(names, defaults, strict=True):
            documented.add(name)
            section, _, field = name.rpartition(".")
            model = sections[section] if section else SweepSpec
            (info,) = [info for key, info in model.model_fields.items() if field in (key, info.alias)]
            value = info.get_default(call_default_factory=True)
            if text_default in ("null", "none"):
                ok = value is None
            elif match := re.fullmatch(r'`"([\w-]+)"`', text_default):
                ok = value == match.group(1)
            elif re.fullmatch(r"[\d.e+-]+", text_default):
                ok = value == float(text_default)
            elif text_default == "the six of the paper":
                ok = len(value) == 6
            else:  # "required", "from the file name", a pointer: said in words
                ok = info.is_required() == (text_default == "required")
            if not ok:
                wrong[name] = (text_default, value)
    assert wrong == {}
    fields = {info.alias or key for key, info in SweepSpec.model_fields.items()}
    fields |= {f"{section}.{key}" for section, model in sections.items() for key in model.model_fields}
    assert fields - documented - set(sections) == set()


def test_the_method_pages_library_example_runs_and_its_closed_loop_checks_out():
    (library,) = [block for block in code_blocks((ROOT / "docs/method.md").read_text(), "python")
                  if "closed_loop(problem" in block]
    names: dict = {"__name__": "method"}
    exec(compile(library, "docs/method.md", "exec"), names)
    solution, loop, best = names["solution"], names["loop"], names["best"]
    assert best.cost.shape == (len(best.policies), 1)
    # model section 6: the whole plant's Psi is base + J within its standard error
    assert abs(loop.psi - (loop.base + solution.J)) < 4 * loop.psi_se


def test_the_readme_is_a_short_guide_naming_the_paper_its_license_and_citation():
    assert len(README.splitlines()) <= 250
    assert 'Wang and Hirche, "Infinite-horizon optimal scheduling for feedback control"' in " ".join(README.split())
    citation = (ROOT / "CITATION.cff").read_text()
    assert 'title: "Infinite-horizon optimal scheduling for feedback control"' in citation
    assert "license: BSD-3-Clause" in citation and (ROOT / "LICENSE").read_text().startswith("BSD 3-Clause License")
    (version,) = re.findall(r'^version = "([^"]+)"$', (ROOT / "pyproject.toml").read_text(), flags=re.M)
    assert f"version: {version}" in citation and f"version {version}" in README


def test_the_development_page_lists_every_benchmark_script():
    text = (ROOT / "docs/development.md").read_text()
    listed = set(re.findall(r"^\| `(\w+\.py)` \|", text.split("## Benchmarks", 1)[1], flags=re.M))
    assert listed == {path.name for path in (ROOT / "benchmarks").glob("*.py")}
