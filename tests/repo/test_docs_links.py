"""Every relative link and image of README.md and docs/**/*.md resolves (fast).

A link's file must exist, relative to the Markdown file that holds it; a link to a
heading of a Markdown file (`file.md#anchor`, or `#anchor` in the same file) must name
one of that file's headings, slugged as GitHub does. Links in code (fenced blocks,
inline `code`) and to other sites are not checked.
"""

from __future__ import annotations

import glob
import os
import re

import pytest

from tests import paths

REPO = paths.REPO
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def markdown_files() -> list[str]:
  files = [os.path.join(REPO, "README.md")]
  files += glob.glob(os.path.join(REPO, "docs", "**", "*.md"), recursive=True)
  return sorted(os.path.relpath(f, REPO) for f in files)


def _unfenced(text: str) -> str:
  """The text without fenced code blocks."""
  return re.sub(r"^(```|~~~).*?^\1[^\n]*$", "", text, flags=re.M | re.S)


def _prose(text: str) -> str:
  """The text without fenced code blocks and inline code spans."""
  return re.sub(r"`[^`\n]*`", "", _unfenced(text))


def slug(heading: str) -> str:
  """GitHub's anchor of a heading: lower case, punctuation but - and _ dropped,
  spaces to hyphens."""
  heading = re.sub(r"<[^>]+>", "", heading).strip().lower()
  heading = re.sub(r"[^\w\- ]", "", heading)
  return heading.replace(" ", "-")


def anchors(path: str) -> set[str]:
  out, seen = set(), {}
  for line in _unfenced(open(path).read()).splitlines():
    m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
    if m:
      base = slug(m.group(1))
      n = seen.get(base, 0)
      seen[base] = n + 1
      out.add(base if n == 0 else f"{base}-{n}")
  return out


def links(doc: str) -> list[str]:
  return LINK.findall(_prose(open(os.path.join(REPO, doc)).read()))


def test_the_link_pattern_finds_links_and_images():
  text = "see [a](b.md#c), ![img](d/e.png) and [x [y]](f.md) `[no](g.md)`"
  assert LINK.findall(_prose(text)) == ["b.md#c", "d/e.png", "f.md"]
  assert slug("2.0.0: the demo run, measured") == "200-the-demo-run-measured"
  assert slug("`digit.py`") == "digitpy"


@pytest.mark.parametrize("doc", markdown_files())
def test_relative_links_resolve(doc):
  broken = []
  here = os.path.dirname(os.path.join(REPO, doc))
  for target in links(doc):
    if re.match(r"^[a-zA-Z][\w+.-]*:", target):  # http:, https:, mailto: ...
      continue
    path, _, anchor = target.partition("#")
    full = os.path.normpath(os.path.join(here, path)) if path else os.path.join(REPO, doc)
    if not os.path.exists(full):
      broken.append(f"{target}: no file {os.path.relpath(full, REPO)}")
    elif anchor and full.endswith(".md") and anchor.lower() not in anchors(full):
      broken.append(f"{target}: no heading #{anchor} in {os.path.relpath(full, REPO)}")
  assert not broken, f"{doc}: broken links:\n  " + "\n  ".join(broken)
