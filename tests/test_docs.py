"""The docs' relative links and images name files that exist, so a renamed or pruned results
folder cannot leave the report pointing at nothing, the report's mechanism table is that of
the folders it reads, and docs/results/ holds the folders its README lists and no others."""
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


MAZE_NAMES = ("three_room", "umaze", "tmaze")


def _listed_folders(readme: str) -> set[str]:
  """The folder names of docs/results/README.md's table: `a/b` names folder a (and a bare
  name after it one of a's subfolders), and `tmaze_…` is spelled out from its row's first
  name."""
  names = set()
  for line in readme.splitlines():
    if not line.startswith("| `"):
      continue
    tokens = re.findall(r"`([^`]+)`", line.split(" | ")[0])
    first, nested = None, False
    for token in tokens:
      if "/" in token:
        names.add(token.split("/")[0])
        nested = True
      elif token.endswith("_…") and token[:-2] in MAZE_NAMES:
        other = next(m for m in MAZE_NAMES if first.startswith(m + "_"))
        names.add(token[:-2] + first[len(other):])
      elif not nested:
        names.add(token)
      first = first or token
  return names


def test_results_holds_only_the_listed_folders_and_stays_small():
  """docs/results/ is what the report reads: every folder in it is listed in its README and
  every listed folder exists, and the whole stays under 60 MB so that a clone stays quick."""
  results = ROOT / "docs" / "results"
  present = {p.name for p in results.iterdir() if p.is_dir()}
  listed = _listed_folders((results / "README.md").read_text())
  assert len(present) > 5
  assert present - listed == set(), "folders the README does not list"
  assert listed - present == set(), "listed folders that are not there"
  size = sum(p.stat().st_size for p in results.rglob("*") if p.is_file())
  assert size < 60e6, f"docs/results/ holds {size / 1e6:.1f} MB"
