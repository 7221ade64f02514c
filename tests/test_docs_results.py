"""docs/results holds what the docs cite, and the docs cite only what it holds.

The rule, both ways:

- A *citation* is a path under ``docs/results`` written in ``README.md`` or a page under
  ``docs/`` (``docs/**/*.md``): either spelled from the repository root
  (``docs/results/adapt.json``) or as a Markdown link target relative to the page
  (``](results/scale.png)`` in ``docs/results.md``, ``](../results/adapt.json)`` in
  ``docs/experiments/adaptation.md``). A trailing ``/`` or punctuation is dropped; a ``*``
  makes it a glob.
- Every citation exists (a file or a folder; a glob matches at least one file).
- Every file under ``docs/results`` is cited, itself or through a folder above it: citing a
  run folder (``docs/results/checkpoints/lgtc-ippo-guided-s2``) covers every file in it, the
  way a run directory is named on a command line; naming ``docs/results`` itself covers
  nothing.

What is only history leaves ``docs/results`` (git keeps it); a page that mentions such a run
names it without the ``docs/results/`` prefix.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]
RESULTS = ROOT / "docs" / "results"
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: A path from the root, or a Markdown link's target (resolved against its page).
ROOTED = re.compile(r"docs/results(?:/[A-Za-z0-9_.*{}-]+)*")
LINK = re.compile(r"\]\(([^)\s#]+)")


def _citations() -> dict[str, set[str]]:
    """Each cited path, relative to the repository root, and the pages citing it."""
    out: dict[str, set[str]] = {}
    for page in PAGES:
        if RESULTS in page.parents:
            continue  # a results file's own Markdown (a table a command wrote) cites nothing
        text, name = page.read_text(), str(page.relative_to(ROOT))
        found = [m.rstrip(".,;:") for m in ROOTED.findall(text)]
        for target in LINK.findall(text):
            path = (page.parent / target).resolve()
            if path == RESULTS or RESULTS in path.parents:
                found.append(str(path.relative_to(ROOT)))
        for f in found:
            out.setdefault(f.rstrip("/"), set()).add(name)
    return out


def _exists(cited: str) -> bool:
    if "*" in cited:
        return any(ROOT.glob(cited))
    return (ROOT / cited).exists()


def test_every_cited_results_path_exists():
    missing = {c: sorted(p) for c, p in _citations().items() if not _exists(c)}
    assert missing == {}


def test_every_results_file_is_cited_itself_or_by_a_folder_above_it():
    cited = set()
    for c in set(_citations()) - {"docs/results"}:
        cited |= {str(p.relative_to(ROOT)) for p in ROOT.glob(c)} if "*" in c else {c}
    uncited = []
    for f in sorted(p for p in RESULTS.rglob("*") if p.is_file()):
        rel = f.relative_to(ROOT)
        if not ({str(rel)} | {str(a) for a in rel.parents}) & cited:
            uncited.append(str(rel))
    assert uncited == []


def test_the_rule_is_checked_on_real_citations():
    cites = _citations()
    assert "docs/results/adapt.json" in cites and len(cites) > 10
