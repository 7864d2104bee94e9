"""docs/results.md lists every committed report, and no report claims a golden that moved."""

from __future__ import annotations

import glob
import os
import re

from tests import golden

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
INDEX = os.path.join(REPO, "docs", "results.md")


def _rows():
  text = open(INDEX).read()
  body = text.split("<!-- results-index: ", 1)[1].split("<!-- results-index end -->", 1)[0]
  rows = []
  for line in body.splitlines()[1:]:
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if len(cells) == 6:
      rows.append(dict(zip(("report", "command", "code", "machine", "wall", "golden"), cells)))
  return text, rows


def test_every_report_is_listed():
  _, rows = _rows()
  listed = {re.search(r"\(([^)]+)\)", r["report"]).group(1) for r in rows}
  reports = {os.path.basename(p) for p in glob.glob(os.path.join(REPO, "docs", "*report*.md"))}
  reports |= {"scaling.md", "baselines.md"}
  assert reports <= listed, f"docs/results.md lacks {sorted(reports - listed)}"


def test_rows_are_current_or_marked_stale_and_name_their_code():
  text, rows = _rows()
  current = golden.fingerprint()
  assert f"Golden fingerprint now: **{current}**" in text, (
      f"docs/results.md: the golden fingerprint is now {current}; update the page "
      "and mark the reports the change invalidates as stale")
  for row in rows:
    if not row["golden"].startswith("stale"):
      assert row["golden"] == current, (
          f"{row['report']}: made at golden {row['golden']}, now {current}: regenerate it "
          "or mark it stale")
    hashes = re.findall(r"source ([0-9a-f]{16})", row["code"])
    if hashes:  # A generated report carries the same identity in its own header.
      path = os.path.join(REPO, "docs", re.search(r"\(([^)]+)\)", row["report"]).group(1))
      assert f"source {hashes[0]}" in open(path).read(), row["report"]
    else:
      assert "commit" in row["code"], row
