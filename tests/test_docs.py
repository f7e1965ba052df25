"""The docs' relative links, images and sweep configs name files that exist, so a renamed or
pruned folder or config cannot leave them pointing at nothing, the report's tables and verdicts
are those of the folders it reads, and docs/results/ holds the folders its README lists and no
others."""
import csv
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

  lines = (ROOT / "docs" / "reproduction.md").read_text().splitlines()
  header = next(line for line in lines if line.startswith("| configuration | U-maze: from pi+"))
  rows = list(map(_cells, _report_table(header)))
  for column, folder in ((1, "fig7_fast_umaze"), (5, "fig7_fast_tmaze")):
    want = [_cells(line)
            for line in mechanism_table(ROOT / "docs" / "results" / folder).splitlines()[2:]]
    assert len(rows) == len(want) == 11, folder
    for got, (_, window, plus, free, contact, walls, routed) in zip(rows, want):
      assert window == "last quarter"
      assert got[column:column + 4] == [plus, f"{free}, {contact}", walls, routed or "-"], \
          (folder, got[0])


def test_every_config_the_docs_run_is_shipped():
  """Each config that a `softdmp sweep NAME ...` or `softdmp bench agents --config NAME ...` of
  the docs names is a file or a name under sweeps/, so a renamed config cannot leave a command
  that stops at its first word."""
  named = []
  for md in _markdown_files():
    for args in re.findall(r"softdmp (?:sweep|bench agents)\b([^`#\n]*)", md.read_text()):
      words = args.split()
      if "--config" in words:
        words = words[words.index("--config") + 1:]
      elif args.lstrip().startswith("agents"):
        continue
      for word in words:
        if word.startswith("-"):
          break
        if word != "..." and not word.isupper() and "<" not in word and "*" not in word:
          named.append((md.relative_to(ROOT), word))
  missing = [(md, name) for md, name in named
             if not (ROOT / name).exists() and not (ROOT / "sweeps" / f"{name}.toml").exists()]
  assert len(named) > 40
  assert not missing, missing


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



_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")
# a quoted "difference [low, high]", each with an optional sign
_TRIPLE = r"([+-]?\d[\d.]*) \[([+-]?[\d.]+), ([+-]?[\d.]+)\]"


def _cells(line: str) -> list[str]:
  """A markdown table row's cells, stripped."""
  return [c.strip() for c in line.strip().strip("|").split(" | ")]


def _report_table(header: str) -> list[str]:
  """The body lines of docs/reproduction.md's table whose header line is `header`."""
  lines = (ROOT / "docs" / "reproduction.md").read_text().splitlines()
  top = lines.index(header)
  body = lines[top + 2:]
  return body[:next((i for i, line in enumerate(body) if not line.startswith("| ")), len(body))]


def _report_labels(label: str) -> list[str]:
  """The folder labels a report row names: "SQL 1e4 / 1e3 / 100" is three SQL rows and
  "softDMP-one (1e4, -1e4) / (1e3, -1e3)" two softDMP-one rows."""
  eta = lambda x: f"{float(x):g}" if abs(float(x)) < 1e4 else str(int(float(x)))
  if label in ("DQN", "DMP"):
    return [label]
  if label.startswith("SQL "):
    return [f"sql eta={eta(e)}" for e in label[4:].split(" / ")]
  method, pairs = label.split(" ", 1)
  method = {"softDMP-one": "softdmp_one", "softDMP-sep": "softdmp_sep"}[method]
  return [f"{method} eta=({eta(a)}, {eta(b)})"
          for a, b in re.findall(r"\(([-\de.]+), ([-\de.]+)\)", pairs)]


def _agrees(quoted: str, value: str) -> bool:
  """A number the report quotes, rounded to its own digits, is the folder's value."""
  digits = len(quoted.split(".")[1]) if "." in quoted else 0
  return abs(float(quoted) - float(value)) <= 0.5 * 10**-digits + 1e-9


def _check_report_table(header: str, columns: list, table) -> int:
  """The report's table whose header line is `header` against `table(folder)`: `columns` maps
  each of its columns to (folder, the folder table's columns it quotes, ", " between them). A
  row of one configuration quotes every number of those cells; a row of several ("a / b / c")
  the first number of each configuration's cell. Returns how many quotes agree."""
  cells = lambda line: [c.replace("**", "") for c in _cells(line)]
  rows = [cells(line) for line in _report_table(header)]
  tables = {folder: {r[0]: r for r in map(cells, table(ROOT / "docs" / "results" / folder)
                                          .splitlines()[2:])}
            for folder in {f for f, _ in columns}}
  checked = 0
  for row in rows:
    labels = _report_labels(row[0])
    assert len(row) == len(columns) + 1, row
    for doc_cell, (folder, quoted_columns) in zip(row[1:], columns):
      parts = doc_cell.split(", ") if len(quoted_columns) > 1 else [doc_cell]
      assert len(parts) == len(quoted_columns), (row[0], doc_cell)
      for part, c in zip(parts, quoted_columns):
        values = [tables[folder][label][c] for label in labels]
        if part == "-":
          assert not any(values), (folder, row[0], values)
          continue
        if len(labels) > 1:
          pairs = [(_NUMBER.findall(q)[:1], _NUMBER.findall(v)[:1])
                   for q, v in zip(part.split(" / "), values, strict=True)]
        else:
          pairs = [(_NUMBER.findall(part), _NUMBER.findall(values[0]))]
        for quoted, value in pairs:
          assert len(quoted) == len(value) > 0, (folder, row[0], part, values)
          assert all(map(_agrees, quoted, value)), (folder, row[0], part, values)
          checked += len(quoted)
  return checked


def test_the_reports_configuration_tables_are_the_folders():
  """docs/reproduction.md's tables of the pre-registered grids (configurations and, at the
  paper's task, mechanism; rows may name several configurations) quote `softdmp table`'s
  cells, rounded as printed, so a redrawn folder cannot leave the report with other numbers."""
  from softdmp_jax.analysis.tables import configuration_table, mechanism_table

  per_maze = lambda *mazes: [(m, [c]) for m in mazes for c in (1, 2, 3)]
  fast = ("| configuration | U-maze success | steps | collisions | T-maze success | steps | "
          "collisions |")
  assert _check_report_table(fast, per_maze("fig7_fast_umaze", "fig7_fast_tmaze"),
                             configuration_table) > 80
  assert _check_report_table("| configuration | success | steps | collisions |",
                             per_maze("fig7_fast_three_room"), configuration_table) > 20
  assert _check_report_table("| configuration | soft success | steps | collisions |",
                             per_maze("fig7_fast_umaze_soft"), configuration_table) > 45
  mazes = ("fig7_paper_umaze", "fig7_paper_tmaze", "fig7_paper_three_room")
  assert _check_report_table(fast + " three-room success | steps | collisions |",
                             per_maze(*mazes), configuration_table) > 150
  mechanism = [(mazes[0], [2]), (mazes[0], [3, 4]), (mazes[0], [6]), (mazes[1], [2]),
               (mazes[1], [3, 4]), (mazes[2], [2]), (mazes[2], [3, 4])]
  header = ("| configuration | U-maze: from pi+ (seeds' range) | V+/\\|V-\\| free, contact | "
            "to Q-'s buffer | T-maze: from pi+ | V+/\\|V-\\| free, contact | three-room: from "
            "pi+ | V+/\\|V-\\| free, contact |")
  assert _check_report_table(header, mechanism, mechanism_table) > 100


_VERDICT = "(supported|contradicted|inconclusive|mixed|no data)"
_METHODS = {"SQL": "sql", "softDMP-one": "softdmp_one", "softDMP-sep": "softdmp_sep"}


def _folder_verdicts(folder: str) -> dict:
  """claims.csv's VERDICT rows: (claim, method or None) -> (outcome, final or provisional)."""
  verdicts = {}
  with open(ROOT / "docs" / "results" / folder / "claims.csv", newline="") as f:
    for row in csv.DictReader(f):
      if row["comparison"] == "VERDICT":
        method = row["a"].split(" ")[0] if row["claim"] == "3" else None
        verdicts[row["claim"], method] = (row["outcome"], row["evidence"].split(":")[0])
  return verdicts


def _cell_verdicts(claim: str, cell: str) -> dict:
  """The verdict words of one cell of a report's claim x maze table: its first word, or for
  claim 3 the word after each method name ("softDMP-one and softDMP-sep contradicted")."""
  if claim != "3":
    return {(claim, None): re.match(_VERDICT, cell).group(1)}
  found = re.match(_VERDICT + " for all three", cell)
  if found:
    return {(claim, m): found.group(1) for m in _METHODS.values()}
  names = "|".join(_METHODS)
  out = {}
  for group, word in re.findall(rf"((?:{names})(?: and (?:{names}))*) {_VERDICT}", cell):
    for name in group.split(" and "):
      assert (claim, _METHODS[name]) not in out, cell
      out[claim, _METHODS[name]] = word
  return out


def _quoted_statistics(text: str, folder: str) -> int:
  """Every "difference [low, high]" that `text` quotes is a comparison of the folder's
  claims.csv, rounded as quoted, as written or as its magnitude ("shorter by 26.8 [10.3,
  43.4]" quotes -26.8 [-43.4, -10.3]), and every single "p 0.005" or "p_holm 0.053, 0.072" a
  p-value of it. Returns how many differences it checked."""
  with open(ROOT / "docs" / "results" / folder / "claims.csv", newline="") as f:
    table = [r for r in csv.DictReader(f) if r["ci95"]]
  rows = [(float(r["difference"]), *map(float, _NUMBER.findall(r["ci95"]))) for r in table]
  for column, values in re.findall(r"\b(p|p_holm) (0\.\d+(?:, 0\.\d+)*)(?![\d-])", text):
    for value in values.split(", "):
      assert any(_agrees(value, r["p_value" if column == "p" else "p_holm"]) for r in table), \
          (folder, column, value)
  quotes = re.findall(_TRIPLE, text)
  for quote in quotes:
    quote = tuple(q.lstrip("+") for q in quote)
    negate = lambda q: q[1:] if q.startswith("-") else "-" + q
    flipped = tuple(map(negate, (quote[0], quote[2], quote[1])))
    assert any(all(map(_agrees, q, map(str, row))) for row in rows for q in (quote, flipped)), \
        (folder, quote)
  return len(quotes)


def test_the_reports_verdicts_are_the_folders():
  """Every verdict word of the report's claim x maze tables, and its "final" or "provisional",
  is that of the folder's claims.csv, and so is every paired difference they quote, so a
  reanalysed folder cannot leave the report with another verdict."""
  tables = {"| claim | U-maze, fast task | T-maze, fast task |":
            [("fig7_fast_umaze", "final"), ("fig7_fast_tmaze", "final")],
            "| claim | U-maze | T-maze | three-room |":
            [("fig7_paper_umaze", "provisional"), ("fig7_paper_tmaze", "final"),
             ("fig7_paper_three_room", "provisional")]}
  checked = differences = 0
  for header, columns in tables.items():
    rows = list(map(_cells, _report_table(header)))
    assert [r[0][:2] for r in rows] == ["1.", "2.", "3.", "4."], header
    verdicts = {folder: _folder_verdicts(folder) for folder, _ in columns}
    assert all(len(v) == 6 for v in verdicts.values()), header
    for row in rows:
      claim = row[0][0]
      for cell, (folder, evidence) in zip(row[1:], columns, strict=True):
        quoted = _cell_verdicts(claim, cell)
        assert quoted, (folder, claim, cell)
        for key, word in quoted.items():
          assert verdicts[folder][key] == (word, evidence), (folder, key, cell[:80])
          checked += 1
        differences += _quoted_statistics(cell, folder)
  assert checked == 30
  assert differences == 19
  # the fast three-room maze's and the soft-acting U-maze's verdicts are prose: "claim 1
  # **mixed, final**", "claim 3 for SQL **contradicted, provisional**"
  text = " ".join((ROOT / "docs" / "reproduction.md").read_text().splitlines())
  for folder, section, end, claims, quoted in (
      ("fig7_fast_three_room", "**The three-room maze, fast task",
       "No MaxPain agent learns this maze", 3, 8),
      ("fig7_fast_umaze_soft", "**The U-maze acting soft", "Acting soft, SQL 0", 6, 8)):
    start = text.index("Verdicts: claim 1", text.index(section))
    prose = text[start:text.index(end, start)]
    verdicts = _folder_verdicts(folder)
    said = re.findall(rf"[Cc]laim (\d)(?: for ({'|'.join(_METHODS)}))? \*\*{_VERDICT}, "
                      r"(final|provisional)\*\*", prose)
    assert len(said) == claims, folder
    for claim, method, word, evidence in said:
      assert verdicts[claim, _METHODS.get(method)] == (word, evidence), (folder, claim, method)
    assert _quoted_statistics(prose, folder) == quoted, folder


def test_the_readmes_verdict_table_is_the_folders():
  """The README's Fig 7 table quotes each grid's best configuration (`softdmp table`'s bold
  row, its success as printed) and every verdict of its claims.csv, "(p)" where it is
  provisional, so a reanalysed folder cannot leave the front page with another verdict."""
  from softdmp_jax.analysis.tables import configuration_table

  lines = (ROOT / "README.md").read_text().splitlines()
  top = next(i for i, line in enumerate(lines) if line.startswith("| claim | fast task: U-maze"))
  rows = [_cells(line) for line in lines[top + 2:top + 8]]
  folders = ("fig7_fast_umaze", "fig7_fast_tmaze", "fig7_fast_three_room",
             "fig7_fast_umaze_soft", "fig7_paper_umaze", "fig7_paper_tmaze",
             "fig7_paper_three_room")
  assert len(_cells(lines[top])) == len(folders) + 1
  assert [r[0][:2] for r in rows] == ["be", "1.", "2.", "3.", "3.", "4."]
  checked = 0
  for column, folder in enumerate(folders, start=1):
    best = [_cells(line.replace("**", "")) for line in
            configuration_table(ROOT / "docs" / "results" / folder).splitlines()[2:]
            if "| **" in line]  # the table's bold row
    label, success = re.fullmatch(r"(.+) (\d\.\d\d \[.+\])", rows[0][column]).groups()
    assert len(best) == 1 and [best[0][0]] == _report_labels(label), (folder, best)
    assert best[0][1] == success, (folder, best)
    verdicts = _folder_verdicts(folder)
    for row in rows[1:]:
      cell = row[column]
      evidence = "provisional" if cell.endswith(" (p)") else "final"
      words = cell.removesuffix(" (p)")
      if row[0].startswith("3. SQL"):
        said = {("3", "sql"): words}
      elif row[0].startswith("3."):  # "both X", "sep X, one Y" or one word for both
        each = dict(part.split(" ") for part in words.split(", ")) if ", " in words else {}
        both = words.removeprefix("both ")
        said = {("3", "softdmp_one"): each.get("one", both),
                ("3", "softdmp_sep"): each.get("sep", both)}
      else:
        said = {(row[0][0], None): words}
      for key, word in said.items():
        assert verdicts[key] == (word, evidence), (folder, key, cell)
        checked += 1
  assert checked == 7 * 6


def test_the_reports_paired_comparisons_are_softdmp_compare():
  """The differences [intervals] the report quotes from `softdmp compare A B` (the paper's
  gamma against 0.99, soft acting against greedy) are cells of `paired_table(A, B)`, rounded
  as quoted."""
  from softdmp_jax.analysis.tables import paired_table

  text = " ".join((ROOT / "docs" / "reproduction.md").read_text().splitlines())
  for a, b, methods, quoted in (
      ("fig7_paper_umaze_gamma09", "fig7_paper_umaze", ["dqn", "sql"], 3),
      ("fig7_fast_umaze_soft", "fig7_fast_umaze", None, 4)):
    command = f"softdmp compare docs/results/{a} docs/results/{b}"
    start = text.index(command)
    paragraph = text[start:text.index("**", start)]
    cells = re.findall(_TRIPLE, paired_table(ROOT / "docs" / "results" / a,
                                            ROOT / "docs" / "results" / b, methods))
    quotes = re.findall(_TRIPLE, paragraph)
    for quote in quotes:
      assert any(all(map(_agrees, quote, cell)) for cell in cells), (a, quote)
    assert len(quotes) == quoted, a

