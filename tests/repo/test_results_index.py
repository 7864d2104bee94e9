"""docs/results.md indexes every committed report (docs/reports/<study>/), and no report
claims a golden that moved."""

from __future__ import annotations

import glob
import os
import re

from tests import golden
from tests import paths

REPO = paths.REPO
DOCS = os.path.join(REPO, "docs")
REPORTS = os.path.join(DOCS, "reports")
INDEX = os.path.join(DOCS, "results.md")
COLUMNS = ("study", "report", "command", "data", "code", "machine", "golden")


def _rows():
  text = open(INDEX).read()
  body = text.split("<!-- results-index: ", 1)[1].split("<!-- results-index end -->", 1)[0]
  rows = []
  for line in body.splitlines()[1:]:
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if len(cells) == len(COLUMNS):
      rows.append(dict(zip(COLUMNS, cells)))
  return text, rows


def _report_path(row) -> str:
  return os.path.normpath(os.path.join(DOCS, re.search(r"\(([^)]+)\)", row["report"]).group(1)))


def test_every_report_is_listed_once_and_lives_in_its_folder():
  _, rows = _rows()
  listed = [_report_path(r) for r in rows]
  assert len(listed) == len(set(listed)), "docs/results.md lists a report twice"
  reports = {os.path.normpath(p) for p in glob.glob(os.path.join(REPORTS, "*", "report.md"))}
  assert reports == set(listed), (
      f"docs/results.md lacks {sorted(os.path.relpath(p, REPO) for p in reports - set(listed))}; "
      f"lists missing {sorted(os.path.relpath(p, REPO) for p in set(listed) - reports)}")
  for folder in glob.glob(os.path.join(REPORTS, "*")):
    assert os.path.isfile(os.path.join(folder, "report.md")), f"{folder} has no report.md"
  # Reports live in docs/reports/ only: none left beside the guides.
  stray = [os.path.basename(p) for p in glob.glob(os.path.join(DOCS, "*report*.md"))
           + glob.glob(os.path.join(DOCS, "*results*.json"))]
  assert not stray, f"move these into docs/reports/<study>/: {stray}"


def test_every_file_of_a_report_folder_is_used():
  """A report folder holds its report, its results JSONs and the images it shows."""
  for report in glob.glob(os.path.join(REPORTS, "*", "report.md")):
    folder = os.path.dirname(report)
    text = open(report).read()
    for name in os.listdir(folder):
      if name == "report.md" or re.fullmatch(r"results(_\w+)?\.json", name):
        continue
      assert name.endswith(".png") and f"]({name})" in text, (
          f"{os.path.relpath(os.path.join(folder, name), REPO)}: not shown by its report")


def test_rows_are_current_or_marked_stale_and_name_their_code():
  text, rows = _rows()
  current = golden.fingerprint()
  assert f"Golden fingerprint now: **{current}**" in text, (
      f"docs/results.md: the golden fingerprint is now {current}; update the page "
      "and mark the reports the change invalidates as stale")
  for row in rows:
    if not row["golden"].startswith("stale"):
      assert row["golden"].split()[0] == current, (
          f"{row['report']}: stands on golden {row['golden']}, now {current}: regenerate it, "
          "carry it forward if the change moved none of its figures, or mark it stale")
    hashes = re.findall(r"source ([0-9a-f]{16})", row["code"])
    if hashes:  # A generated report carries the same identity in its own header.
      assert f"source {hashes[0]}" in open(_report_path(row)).read(), row["report"]
    else:
      assert "commit" in row["code"], row


def test_findings_has_one_section_per_report_marked_as_the_index_marks_it():
  """docs/findings.md: every indexed report is linked from one section, which says
  "Current." or "Stale" as its row in docs/results.md does."""
  _, rows = _rows()
  stale = {_report_path(r): r["golden"].startswith("stale") for r in rows}
  text = open(os.path.join(DOCS, "findings.md")).read()
  assert "## This round\n" in text
  seen = {}
  for section in re.split(r"^## ", text, flags=re.M)[1:]:
    for target in re.findall(r"\]\((reports/[^)#]+/report\.md)\)", section):
      path = os.path.normpath(os.path.join(DOCS, target))
      marked = "**Stale**" in section
      assert marked != ("**Current.**" in section), (
          f"docs/findings.md: the section of {target} says neither or both of Current / Stale")
      seen[path] = marked
  missing = sorted(os.path.relpath(p, REPO) for p in set(stale) - set(seen))
  assert not missing, f"docs/findings.md has no section for {missing}"
  wrong = sorted(os.path.relpath(p, REPO) for p in stale if seen[p] != stale[p])
  assert not wrong, f"docs/findings.md marks these otherwise than docs/results.md: {wrong}"
