"""The docs' relative links and images name files that exist, so a renamed or pruned results
folder cannot leave the report pointing at nothing."""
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
