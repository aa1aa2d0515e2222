"""The documentation: the site builds strictly, the API reference covers every public name,
every public name's docstring has examples and they run, the texts carry no internal labels,
and the version is one number everywhere."""

import doctest
import importlib.util
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import codesign

ROOT = Path(__file__).resolve().parents[1]

#: The user-facing texts that must speak to users: no label of a round of work, no issue
#: number, no path outside the repository.
TEXTS = ["README.md", "CHANGELOG.md", "docs", "codesign", "problems", "notebooks", "benchmarks"]
LABELS = re.compile(r"\bsession \d+|\bsessions? \d+[–-]\d+|\bissues? #\d+|\bround \d+ of work|\.\./shared/|\bshared/(paper|REFERENCES)", re.IGNORECASE)


def _texts():
    for entry in TEXTS:
        path = ROOT / entry
        files = [path] if path.is_file() else [p for p in path.rglob("*")
                                               if p.suffix in {".py", ".md", ".ipynb", ".cpp", ".h", ".yml"}]
        yield from (p for p in files if "results" not in p.relative_to(ROOT).parts[:2] or p.suffix == ".md")


def test_no_internal_labels_in_user_texts():
    found = []
    for path in _texts():
        for k, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if LABELS.search(line):
                found.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()[:100]}")
    assert not found, "internal labels in user texts:\n" + "\n".join(found[:20])


def test_the_api_reference_covers_every_public_name():
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    documented = set(re.findall(r"^::: (codesign[\w.]*)$", text, flags=re.M))
    missing = [name for name in codesign.__all__
               if f"{getattr(codesign, name).__module__}.{name}" not in documented]
    assert not missing, f"docs/api.md documents no ::: entry for {missing}"


@pytest.mark.parametrize("name", codesign.__all__)
def test_every_public_name_has_examples_that_run(name):
    """numpydoc's Examples section, executed: a doctest that fails here is a wrong docstring."""
    obj = getattr(codesign, name)
    doc = inspect.getdoc(obj) or ""
    assert "\nExamples\n--------\n" in doc, f"codesign.{name}'s docstring has no Examples section"
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = finder.find(obj, f"codesign.{name}", globs={})
    assert tests and tests[0].examples, f"codesign.{name}'s Examples have no example"
    report = []
    for test in tests:
        runner.run(test, out=report.append)
    assert runner.failures == 0, f"codesign.{name}'s examples fail:\n" + "".join(report)[-3000:]


def test_the_version_is_one_number_everywhere():
    from codesign.cli import main

    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    released = re.findall(r"^## \[?(\d+\.\d+\.\d+)\]?", changelog, flags=re.M)
    assert released and released[0] == codesign.__version__, (released[:1], codesign.__version__)
    assert released[-1] == "0.1.0", "the changelog starts at 0.1.0"
    out = subprocess.run([sys.executable, "-m", "codesign", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"codesign {codesign.__version__}", out
    assert main(["--version"]) == 0


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mkdocstrings") is None,
                    reason="the [docs] extra is not installed")
def test_the_site_builds_strictly(tmp_path):
    """mkdocs build --strict: every link, page and API entry resolves, and no warning."""
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, env={**__import__("os").environ,
                                                                       "NO_MKDOCS_2_WARNING": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text(encoding="utf-8")
    for name in codesign.__all__:
        assert f'id="{getattr(codesign, name).__module__}.{name}"' in api, f"{name} is not rendered in the API page"
