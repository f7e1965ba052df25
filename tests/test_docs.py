"""The docs' relative links and images name files that exist, so a renamed or pruned results
folder cannot leave the report pointing at nothing, and the report's mechanism table is that of
the folders it reads."""
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _markdown_files():
  return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
          *sorted((ROOT / "sweeps").rglob("*.md"))]


def test_every_relative_link_of_the_docs_names_a_file():
  missing = []
  for md in _markdown_files():
    for target in re.findall(r"\]\(([^)\s]+)\)", md.read_text()):
      if re.match(r"[a-z]+:", target) or target.startswith("#"):
        continue  # a URL or an anchor of the same page
      if not (md.parent / target.split("#")[0]).exists():
        missing.append(f"{md.relative_to(ROOT)}: {target}")
  assert len(_markdown_files()) > 5
  assert not missing, "links to nothing:\n" + "\n".join(missing)


def test_the_reports_mechanism_table_is_the_folders():
  """docs/reproduction.md's mechanism table of the pre-registered U- and T-maze grids quotes
  `analysis.tables.mechanism_table` of their folders, row for row, so a redrawn folder
  cannot leave the report with other numbers."""
  from softdmp_jax.analysis.tables import mechanism_table

  cells = lambda line: [c.strip() for c in line.strip("|").split(" | ")]
  lines = (ROOT / "docs" / "reproduction.md").read_text().splitlines()
  top = next(i for i, line in enumerate(lines)
             if line.startswith("| configuration | U-maze: from pi+"))
  rows = []
  for line in lines[top + 2:]:
    if not line.startswith("| "):
      break
    rows.append(cells(line))
  for column, folder in ((1, "fig7_fast_umaze"), (5, "fig7_fast_tmaze")):
    want = [cells(line)
            for line in mechanism_table(ROOT / "docs" / "results" / folder).splitlines()[2:]]
    assert len(rows) == len(want) == 11, folder
    for got, (_, window, plus, free, contact, walls, routed) in zip(rows, want):
      assert window == "last quarter"
      assert got[column:column + 4] == [plus, f"{free}, {contact}", walls, routed or "-"], \
          (folder, got[0])
