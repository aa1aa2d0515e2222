"""MkDocs hooks: pages generated from the code, so that they cannot drift from it.

* ``cli.md``: the ``<!-- cli-reference -->`` marker becomes the ``--help`` of the parser and of
  each of its commands, from :func:`codesign.arguments.build_parser` itself.
* ``changelog.md``: the ``<!-- changelog -->`` marker becomes the repository's ``CHANGELOG.md``.
* the docstrings' Sphinx roles (``:class:`~codesign.Problem```), which the numpy-style
  docstrings keep for readers of the source, are shown as code: ``Problem`` (the ``~`` form by
  its last name, as Sphinx does).
* ``figures/``: the benchmarks' figures, served from ``benchmarks/results`` (one copy, in the
  repository, of each).
"""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cli_reference() -> str:
    from codesign.arguments import build_parser as _parser

    os.environ.setdefault("COLUMNS", "100")  # argparse wraps its help at the terminal's width
    parser = _parser()
    parts = ["## codesign", "", "```", parser.format_help().rstrip(), "```", ""]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                parts += [f"## codesign {name}", "", "```", sub.format_help().rstrip(), "```", ""]
    return "\n".join(parts)


#: The figures the pages show, as ``figures/NAME`` -> the file under benchmarks/results.
FIGURES = {
    "high_dim.png": "high_dim.png",
    "galerkin_dimension.png": "galerkin_dimension.png",
    "comparison.png": "compare_planar/comparison.png",
    "rho_bands.png": "paper_iv_a/rho_bands.png",
    "planar_pinn_trajectories.png": "gallery/planar_pinn_trajectories.png",
    "stochastic_lqr_trajectories.png": "gallery/stochastic_lqr_trajectories.png",
}


def on_files(files, config):
    from mkdocs.structure.files import File

    for name, source in FIGURES.items():
        files.append(File.generated(config, f"figures/{name}", abs_src_path=str(ROOT / "benchmarks/results" / source)))
    return files


def on_page_markdown(markdown: str, page, config, files) -> str:
    if "<!-- cli-reference -->" in markdown:
        markdown = markdown.replace("<!-- cli-reference -->", _cli_reference())
    if "<!-- changelog -->" in markdown:
        text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
        markdown = markdown.replace("<!-- changelog -->", text.split("\n", 1)[1])  # less its own title
    return markdown


_ROLE = re.compile(r":(?:class|func|mod|meth|attr|data|exc|obj):<code>(~?)([^<]+)</code>")


def _role(match) -> str:
    short, name = match.group(1), match.group(2)
    return f"<code>{name.rsplit('.', 1)[-1] if short else name}</code>"


def on_page_content(html: str, page, config, files) -> str:
    return _ROLE.sub(_role, html)
