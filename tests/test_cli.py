"""The command line: configs validated before anything runs, sweeps write complete results."""
import csv
import dataclasses
import json
import pathlib
import shutil

import numpy as np
import pytest

from softdmp_jax import cli, results
from softdmp_jax.config import SWEEP_DIR, ConfigError, load_config, load_spec, saved_spec
from softdmp_jax.spec import ABSENT_MEANS


def test_every_command_prints_its_help():
  """`softdmp CMD --help` formats for every command (argparse cannot print some argument
  layouts, e.g. a tuple metavar of a positional, and fails only when asked for help)."""
  import argparse

  def walk(parser, path):
    yield path, parser
    for action in parser._actions:
      if isinstance(action, argparse._SubParsersAction):
        for name, sub in action.choices.items():
          yield from walk(sub, [*path, name])

  helps = {" ".join(path): p.format_help() for path, p in walk(cli.build_parser(), [])}
  assert {"compare", "sweep", "bench"} <= set(helps) and len(helps) > 10
  assert all(h.startswith("usage: softdmp") for h in helps.values())


@pytest.mark.parametrize("override, fragment", [
    ("qvi.gamma=1.0", "qvi.gamma: gamma must lie in [0, 1)"),
    ("qvi.gamma=-0.1", "qvi.gamma: gamma must lie in [0, 1)"),
    ("qvi.eta=[0.0, nan]", "qvi.eta[1]: NaN is not allowed as an eta"),
    ("qvi.etta=[1.0]", "unknown key 'qvi.etta'"),
    ("solver.tol=1e-3", "unknown section 'solver'"),
    ("mdp.kind='torus'", "mdp.kind: must be one of ['grid', 'chain', 'layout']"),
    ("qvi.max_iters=1.5", "qvi.max_iters: expected an integer"),
    ("qvi.eta_plus=[10.0]", "qvi.eta_plus and qvi.eta_minus are pairs"),
    ("qvi.eta_minus=[1.0]", "qvi.eta_minus: must be <= 0"),
    ("qvi.horizon=0", "qvi.horizon: must be"),
])
def test_bad_values_give_one_message_naming_the_key(override, fragment):
  with pytest.raises(ConfigError) as err:
    load_config("chain_eta", [override])
  assert fragment in str(err.value)
  assert "chain_eta.toml" in str(err.value)


def test_learning_config_checks():
  with pytest.raises(ConfigError, match="eta_plus >= 0"):
    load_config("gridworld_qlearning", ["run=[{method='softdmp_one', eta_plus=-1.0, eta_minus=-1.0}]"])
  with pytest.raises(ConfigError, match="takes eta"):
    load_config("gridworld_qlearning", ["run=[{method='sql'}]"])
  with pytest.raises(ConfigError, match="multiple of learning.chunk_steps"):
    load_config("gridworld_qlearning", ["learning.n_steps=1500"])
  with pytest.raises(ConfigError, match="no such sweep config"):
    load_config("no_such_sweep")


def test_maze_learning_config_checks(tmp_path, capsys):
  with pytest.raises(ConfigError, match="fixes its etas"):
    load_config("smoke_maze", ["run=[{method='dqn', eta=1.0}]"])
  with pytest.raises(ConfigError, match="unknown key 'env.camera'"):
    load_config("smoke_maze", ["env.camera=true"])
  with pytest.raises(ConfigError, match="both 0"):
    load_config("smoke_maze", ["env.image_height=0"])
  with pytest.raises(ConfigError, match="learning.gamma_minus: gamma must lie"):
    load_config("umaze", ["learning.gamma_minus=1.0"])
  with pytest.raises(ConfigError, match="NaN"):
    load_config("tmaze", ["run=[{method='sql', eta=nan}]"])
  cfg = load_config("umaze")
  assert [r["method"] for r in cfg["run"]].count("softdmp_sep") == 5 and len(cfg["run"]) == 17
  with pytest.raises(ConfigError, match=r"run\[0\].epsilon: .*\[0, 1\]"):
    load_config("smoke_maze", ["run=[{method='sql', eta=0.0, epsilon=1.5}]"])
  # a run's own final epsilon reaches its agents' hyperparameters; the others keep [learning]'s
  from softdmp_jax.deep.sweep import grid_hparams
  two = load_spec("smoke_maze", ["learning.epsilon=0.05", "run=[{method='sql', eta=0.0}, "
                                 "{label='eps', method='sql', eta=0.0, epsilon=0.2}]"])
  hp = grid_hparams(two.runs, 2, two.defaults)
  np.testing.assert_allclose(hp.epsilon, [0.05, 0.05, 0.2, 0.2])
  code = cli.main(["sweep", "smoke_maze", "--set", "env.maze='no_such_maze'", "--out",
                   str(tmp_path)])
  err = capsys.readouterr().err
  assert code == 2 and "no_such_maze" in err and err.count("\n") == 1
  assert not (tmp_path / "smoke_maze").exists()


@pytest.mark.parametrize("configs, fragment", [
    (["umaze", "smoke_maze"], "env.image_height differs (umaze: 32, smoke_maze: 8)"),
    (["umaze", "umaze"], "share the name 'umaze'"),
    (["umaze", "chain_eta"], "chain_eta is a qvi sweep"),
])
def test_joint_sweeps_must_share_one_program(tmp_path, capsys, configs, fragment):
  code = cli.main(["sweep", *configs, "--out", str(tmp_path)])
  err = capsys.readouterr().err
  assert code == 2 and fragment in err and err.count("\n") == 1, err
  assert not any(tmp_path.iterdir())


def test_fig7_mazes_may_run_jointly():
  from softdmp_jax.config import joint_problem

  specs = [load_spec(m) for m in ("umaze", "tmaze", "three_room")]
  assert joint_problem(specs) is None  # three-room's own alpha is a per-agent leaf
  specs[2] = load_spec("three_room", ["learning.n_steps=1000"])
  assert "learning.n_steps differs" in joint_problem(specs)


def test_cli_rejects_malformed_maze_before_running(tmp_path, capsys):
  bad = tmp_path / "bad.txt"
  bad.write_text("S..\n.#\n..G\n")
  code = cli.main(["sweep", "gridworld_qvi", "--set", f"mdp.maze='{bad}'", "--out",
                   str(tmp_path)])
  err = capsys.readouterr().err
  assert code == 2 and "line 2 has 2 cells" in err and err.count("\n") == 1
  assert not (tmp_path / "gridworld_qvi").exists()


@pytest.mark.parametrize("overrides,fragment", [
    (["mdp.kind='grid'"], 'robot maze\'s layout; its cell grid as a grid world is '
     'layout_grid_maze (mdp.kind = "layout")'),
    (["mdp.maze='gridworld_umaze_9x9'"], 'a plain grid world file? grid_maze reads those'),
])
def test_grid_and_layout_files_mixed_up_say_which_kind_reads_them(tmp_path, capsys, overrides,
                                                                  fragment):
  args = [a for o in overrides for a in ("--set", o)]
  code = cli.main(["sweep", "maze_layouts_qvi", *args, "--out", str(tmp_path)])
  err = capsys.readouterr().err
  assert code == 2 and fragment in err and err.count("\n") == 1
  assert not (tmp_path / "maze_layouts_qvi").exists()


def test_list_shows_shipped_sweeps(capsys):
  assert cli.main(["list"]) == 0
  out = capsys.readouterr().out
  for name in ("chain_eta", "gridworld_qvi", "gridworld_qlearning", "smoke_maze", "umaze",
               "tmaze", "three_room", "umaze_behaviour", "maze_layouts_qvi",
               "umaze_fast_grid", "tmaze_fast_grid", "three_room_fast_grid"):
    assert name in out
  assert "invalid" not in out


def test_fast_grids_of_the_three_mazes_run_as_one_program(capsys):
  """The fast task's grids differ only in their maze: any of them run as one batch (the
  documented GPU command pairs two). --dry-run checks the configs, loads the mazes and sizes
  the joint grid's state."""
  assert cli.main(["sweep", "umaze_fast_grid", "tmaze_fast_grid", "three_room_fast_grid",
                   "--dry-run"]) == 0
  out = capsys.readouterr()
  cfgs = json.loads(out.out)
  assert [c["env"]["maze"] for c in cfgs] == ["umaze", "tmaze", "three_room"]
  assert {len(c["run"]) for c in cfgs} == {6}
  # 180 agents x (two buffers of 80,000 at 8x8 for the softDMP-sep rows, one for the rest)
  assert "180 agents): fits an 80 GB H100" in out.err and "GiB on one device" in out.err


def test_a_config_extends_another():
  """experiment.extends: a config is its base's values with its own replacing them key by
  key, a [[run]] list replacing the base's, never the base's name; chains resolve, cycles and
  bad bases give one message."""
  base, tmaze = load_config("umaze_fast_grid"), load_config("tmaze_fast_grid")
  assert tmaze["experiment"]["name"] == "tmaze_fast_grid" and tmaze["env"]["maze"] == "tmaze"
  for section in ("env", "learning"):
    assert {k: v for k, v in tmaze[section].items() if k != "maze"} == \
        {k: v for k, v in base[section].items() if k != "maze"}
  assert tmaze["run"] == base["run"]
  assert load_config("three_room")["learning"]["alpha"] == 0.03  # the paper's, its own
  assert load_config("tmaze")["learning"]["alpha"] == load_config("umaze")["learning"]["alpha"]


def test_extends_chains(tmp_path):
  (tmp_path / "a.toml").write_text('[experiment]\nextends = "tmaze_fast_grid"\nname = "mine"\n'
                                   '[learning]\nseeds = 2\n'
                                   '[[run]]\nmethod = "dqn"\n')
  cfg = load_config(tmp_path / "a.toml")  # a -> tmaze_fast_grid (in sweeps/) -> umaze_fast_grid
  assert cfg["experiment"]["name"] == "mine" and cfg["env"]["maze"] == "tmaze"
  assert cfg["learning"]["seeds"] == 2 and cfg["learning"]["robots"] == 8
  assert [r["method"] for r in cfg["run"]] == ["dqn"]


@pytest.mark.parametrize("files, message", [
    ({"b": 'extends = "c"', "c": 'extends = "b"'}, "makes a cycle"),
    ({"b": 'extends = "no_such_base"'}, "no_such_base: no such sweep config"),
    ({"b": "extends = 3"}, "extends must be a config's name"),
    ({"b": 'extends = "umaze_fast_grid"\n[env]\nmaz = 1'}, "unknown key 'env.maz'"),
])
def test_extends_errors_give_one_message(tmp_path, files, message):
  for name, text in files.items():
    (tmp_path / f"{name}.toml").write_text(f"[experiment]\n{text}\n")
  with pytest.raises(ConfigError, match=message):
    load_config(tmp_path / "b.toml")


def test_qvi_sweep_writes_results(tmp_path):
  assert cli.main(["sweep", "gridworld_qvi", "--no-progress", "--out", str(tmp_path),
                   "--set", "qvi.eta=[-inf, 0.0, inf]"]) == 0
  out = tmp_path / "gridworld_qvi"
  for f in ("config.json", "manifest.json", "arrays.npz", "summary.csv", "grid_values.png",
            "grid_policies.png"):
    assert (out / f).is_file(), f
  rows = list(csv.DictReader(open(out / "summary.csv")))
  assert [r["eta"] for r in rows] == ["-inf", "0", "+inf"]
  assert all(r["converged"] == "True" for r in rows)
  arrays = np.load(out / "arrays.npz")
  assert arrays["v"].shape == (3, 76)
  manifest = json.load(open(out / "manifest.json"))
  assert manifest["versions"]["jax"] and manifest["device"]["platform"] == "cpu"
  assert json.load(open(out / "config.json"))["qvi"]["eta"][1] == 0.0


def test_layout_qvi_sweep_reaches_the_goal_by_the_shortest_path(tmp_path):
  """The robot T-maze's own cell grid as a grid world (mdp.kind = "layout"): one state per
  free cell, start and goal where the layout puts the robot and the goal post, and acting
  greedily on the max operator's fixed point takes a breadth-first search's fewest moves."""
  from softdmp_jax.envs.layout import load_layout
  from softdmp_jax.tabular.mdp import layout_grid_maze
  from test_tabular import _moves_to

  layout, m = load_layout("tmaze"), layout_grid_maze("tmaze", -0.5, 5.0)
  assert m.name == "tmaze"
  assert m.num_states == sum(row.count(".") + row.count("S") + row.count("G")
                             for row in layout.grid)
  rows = len(layout.grid)
  metres = lambda s: (m.cells[s][1] * layout.cell, (rows - 1 - m.cells[s][0]) * layout.cell)
  np.testing.assert_allclose(metres(int(m.start)), layout.start)
  np.testing.assert_allclose(metres(int(np.flatnonzero(m.absorbing)[0])), layout.goal)
  assert cli.main(["sweep", "maze_layouts_qvi", "--no-progress", "--out", str(tmp_path),
                   "--set", "mdp.maze=tmaze", "--set", "qvi.eta=[inf]"]) == 0
  row, = csv.DictReader(open(tmp_path / "maze_layouts_qvi" / "summary.csv"))
  shortest = _moves_to(m, np.flatnonzero(m.absorbing))[m.start]
  assert int(row["greedy_steps_to_goal"]) == shortest > 0
  # behaviour.csv follows each policy from the start: greedy on Q*_max, the shortest path
  behaviour = {(r["method"], r["eta"], r["reading"]): r
               for r in csv.DictReader(open(tmp_path / "maze_layouts_qvi" / "behaviour.csv"))}
  greedy = behaviour["sql", "+inf", "greedy"]
  assert float(greedy["reach"]) == pytest.approx(1.0, abs=1e-5)
  assert float(greedy["steps"]) == pytest.approx(shortest) and float(greedy["bumps"]) == 0
  assert len(behaviour) == 2 + 2 * 6 and greedy["from_plus"] == ""
  assert 0 < float(behaviour["maxpain", "(+inf, -inf)", "greedy"]["from_plus"]) < 1
  assert (tmp_path / "maze_layouts_qvi" / "behaviour.png").stat().st_size > 10_000
  # with no eta >= 0 there is no SQL row, and the MaxPain pairs' rows do not depend on them
  assert cli.main(["sweep", "maze_layouts_qvi", "--no-progress", "--out", str(tmp_path / "neg"),
                   "--set", "mdp.maze=tmaze", "--set", "qvi.eta=[-inf]"]) == 0
  alone = {(r["method"], r["eta"], r["reading"]): r for r in
           csv.DictReader(open(tmp_path / "neg" / "maze_layouts_qvi" / "behaviour.csv"))}
  assert alone == {k: r for k, r in behaviour.items() if k[0] == "maxpain"} and len(alone) == 12


def test_learning_sweep_small(tmp_path):
  assert cli.main(["sweep", "gridworld_qlearning", "--no-progress", "--out", str(tmp_path),
                   "--set", "learning.seeds=2", "--set", "learning.n_steps=1000",
                   "--set", "learning.chunk_steps=500", "--set", "learning.max_episodes=50"]) == 0
  out = tmp_path / "gridworld_qlearning"
  rows = list(csv.DictReader(open(out / "summary.csv")))
  assert len(rows) == 3 and all(float(r["episodes_mean"]) > 0 for r in rows)
  assert (out / "learning_curves.png").is_file()
  assert (out / "groups" / "sql.npz").is_file() and (out / "groups" / "softdmp_sep.npz").is_file()
  group = np.load(out / "groups" / "sql.npz")
  assert group["q"].shape[0] == 4 and np.all(group["steps"] == 1000)


@pytest.mark.parametrize("flags, message", [
    (["--coordinator", "localhost:1234"], "go together"),
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    (["--coordinator", "h:99999", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    (["--coordinator", "h:1234", "--num-processes", "0", "--process-id", "0"], ">= 1"),
    (["--coordinator", "h:1234", "--num-processes", "2", "--process-id", "2"], "[0, 2)"),
    (["--distributed", "--process-id", "1"], "either it or the three"),
])
def test_multi_process_flags_are_checked_before_jax_starts(flags, message, capsys):
  assert cli.main(flags + ["list"]) == 2
  assert message in capsys.readouterr().err


def test_process_shares_cover_the_grid_once():
  from softdmp_jax.distributed import share

  for n, p in [(85, 2), (85, 8), (14, 4), (3, 4)]:
    idx = [i for k in range(p) for i in range(n)[share(n, k, p)]]
    assert idx == list(range(n))
    sizes = [len(range(n)[share(n, k, p)]) for k in range(p)]
    assert max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize("flags, message", [
    (["agents", "--buffer-size", "0"], "--buffer-size must be a positive integer"),
    (["agents", "--agents", "-3"], "--agents must be a positive integer"),
    (["env", "--batches", "16", "0"], "--batches must be positive integers"),
    (["agents", "--ls-iterations", "20", "0"], "--ls-iterations must be positive integers"),
    (["agents", "--timesteps", "0.02", "nan"], "--timesteps must be positive seconds"),
    (["agents", "--timesteps", "0.03"], "must be a multiple of timestep (0.03)"),
    (["agents", "--config", "umaze_fast_grid", "--timesteps", "0.03"],
     "control_period (0.4) must be a multiple of timestep (0.03)"),
    (["agents", "--config", "umaze_fast_grid", "--agents", "3"],
     "--agents cannot go with --config"),
    (["agents", "--config", "umaze_fast_grid", "--maze", "umaze", "--robots", "2"],
     "--maze, --robots cannot go with --config"),
    (["agents", "--set", "learning.seeds=2"], "--set needs --config"),
    (["agents", "--config", "no_such_sweep"], "no such sweep config"),
    (["agents", "--config", "umaze_fast_grid", "--set", "learning.seedz=2"],
     "unknown key 'learning.seedz'"),
    (["agents", "--config", "chain_eta"], "takes maze_learning sweeps; chain_eta is a qvi"),
    (["env", "--config", "umaze_fast_grid", "tmaze_fast_grid"], "takes one sweep"),
])
def test_bench_sizes_are_checked_before_anything_compiles(flags, message, capsys):
  assert cli.main(["bench", *flags]) == 2
  assert message in capsys.readouterr().err


def test_bench_config_times_the_sweeps_own_program():
  """`bench agents --config` builds the grid `softdmp sweep` would run (its agents, env, learner
  and robots), with only the chunk's length and the warm-up its own; `bench env --config`
  takes the config's task."""
  from softdmp_jax.bench.agents import config_setup
  from softdmp_jax.bench.env import config_task
  from softdmp_jax.sweeps import prepare

  cfgs = [load_spec(c, ["learning.seeds=1"]) for c in ("umaze_fast_grid", "tmaze_fast_grid")]
  layouts = prepare(cfgs).tasks
  setup = config_setup(cfgs, layouts, steps=7, ls_iterations=5)
  assert len(setup.keys) == 12 and setup.hp.epsilon.shape == (12,)  # 2 mazes x 6 runs x 1 seed
  assert setup.info["maze"] == "umaze_fast_grid+tmaze_fast_grid"
  assert setup.cfg.robots == 8 and setup.cfg.buffer_size == 80_000 and setup.cfg.hidden == 64
  assert setup.cfg.chunk_steps == setup.cfg.n_steps == 7 and setup.cfg.min_replay == 64
  o = setup.env.options
  assert (o.linear_velocity, o.control_period, o.ls_iterations, o.substeps) == (0.26, 0.4, 5, 20)
  assert config_setup(cfgs[:1], layouts[:1], 7, timestep=0.04).env.options.substeps == 10
  task = config_task(cfgs[0])
  assert task["linear_velocity"] == 0.26 and task["ls_iterations"] == 20
  assert "image_size" not in task and "obs_keys" not in task


def test_redraw_rebuilds_a_sweep_from_its_files(tmaze_sweep, tmp_path, capsys):
  """`softdmp redraw` draws a maze sweep's summary and figures again from agents.npz: a
  T-maze sweep's summary.csv comes back byte for byte, from the finished files and
  from an interrupted run's .partial ones alike."""
  committed = tmaze_sweep
  done, partial = tmp_path / "done", tmp_path / "partial"
  for d in (done, partial):
    shutil.copytree(committed, d)
    for name in ("summary.csv", "learning_curves.png", "scatter.png"):
      (d / name).unlink()
  (partial / "agents.npz").rename(partial / "agents.partial.npz")
  (partial / "manifest.json").rename(partial / "manifest.partial.json")
  assert cli.main(["redraw", str(done), str(partial), "--smooth", "3"]) == 0
  for d in (done, partial):
    assert (d / "summary.csv").read_bytes() == (committed / "summary.csv").read_bytes()
    assert (d / "learning_curves.png").stat().st_size > 10_000
    assert (d / "scatter.png").stat().st_size > 10_000
    assert (d / "success.png").stat().st_size > 10_000
  assert "from agents.partial.npz" in capsys.readouterr().out
  # the success figure: a panel per best configuration, each seed's own last quarter in its
  # legend as seeds.csv has it
  from softdmp_jax.analysis import report
  cfg = json.loads((done / "config.json").read_text())
  with np.load(done / "agents.npz") as f:
    agents = {k: f[k] for k in f.files}
  per_run = report.split_runs(agents, cfg["learning"]["seeds"], range(len(cfg["run"])))
  spec = saved_spec(cfg, "config.json")
  rows, _ = report.summarize(spec, per_run)
  best = report.best_per_method(rows)
  fig = report.success_figure(spec, per_run, best, "t")
  seeds = {(r["label"], int(r["seed"])): float(r["success_own_last_quarter"])
           for r in csv.DictReader(open(done / "seeds.csv"))}
  assert len(fig.axes) == len(best)
  for ax, r in zip(fig.axes, best):
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == [f"seed {j}: {seeds[(r['label'], j)]:.2f}" for j in range(cfg["learning"]["seeds"])]
  report.plots.plt.close(fig)
  assert cli.main(["redraw", str(tmp_path)]) == 2
  assert "not the results folder of a maze sweep" in capsys.readouterr().err
  assert cli.main(["redraw", str(done), "--smooth", "0"]) == 2
  assert "--smooth must be a positive integer" in capsys.readouterr().err
  cfg = json.loads((done / "config.json").read_text())
  del cfg["learning"]["max_episodes"]
  (done / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["redraw", str(done)]) == 2
  assert "config.json or agents.npz lacks 'max_episodes'" in capsys.readouterr().err


def test_table_quotes_summary_and_claims(tmaze_sweep, tmp_path, capsys):
  """`softdmp table` prints a sweep's configurations as summary.csv has them (success over
  the agents' own last quarter with its interval, the best in bold, the flags of a
  configuration still rising, with untrained modules or with agents at 0 success) and each
  claim's VERDICT row of claims.csv, per folder."""
  folder = tmp_path / "tmaze"
  shutil.copytree(tmaze_sweep, folder)
  rows = list(csv.DictReader(open(folder / "summary.csv")))
  seeds = list(csv.DictReader(open(folder / "seeds.csv")))
  for r in rows:  # the flag counts the agents' rows at 0 success over their last quarter
    mine = [s for s in seeds if s["label"] == r["label"]]
    assert int(r["seeds_at_zero_success"]) == sum(
        float(s["success_own_last_quarter"]) == 0 for s in mine)
    assert all(int(s["goal_episodes"]) > 0 for s in mine if float(s["success_own_last_quarter"]))
  rows[1]["success_still_rising"], rows[2]["untrained_seeds"] = "True", "2"
  rows[3]["seeds_at_zero_success"] = "3"
  results.save_csv(folder / "summary.csv", rows)
  out = tmp_path / "t.md"
  assert cli.main(["table", str(folder), str(tmaze_sweep), "--out", str(out)]) == 0
  text = out.read_text()
  first, mechanism = text.split("### ")[1].split("What the MaxPain agents acted on:")
  lines = {line.split(" | ")[0].lstrip("| "): line for line in first.splitlines()
           if line.startswith("| ")}
  best = max(rows, key=lambda r: float(r["success_own_last_quarter"]))
  for r in rows:
    line = lines[r["label"]]
    success = f"{float(r['success_own_last_quarter']):.2f} {r['success_own_ci95']}"
    assert success in line and f"{float(r['step_length_last_quarter']):.1f}" in line
    assert (f"**{success}**" in line) == (r is best), line
  assert "still rising" in lines[rows[1]["label"]]
  assert "| DMP | last quarter |" in mechanism  # the mechanism table follows the folder's
  assert "2 seeds untrained" in lines[rows[2]["label"]]
  assert "3 seeds at 0 success" in lines[rows[3]["label"]]
  verdicts = [r for r in csv.DictReader(open(folder / "claims.csv"))
              if r["comparison"] == "VERDICT"]
  claim1 = next(r for r in verdicts if r["claim"] == "1")
  row1 = next(line for line in text.splitlines() if line.startswith("| 1. "))
  assert row1.count(claim1["outcome"]) == 2 and "provisional" in row1  # 5 seeds, both folders
  assert text.count("### ") == 3 and "interrupted run" not in text
  (folder / "agents.npz").rename(folder / "agents.partial.npz")
  assert cli.main(["table", str(folder)]) == 0
  assert "an interrupted run (agents.partial.npz)" in capsys.readouterr().out
  assert cli.main(["table", str(tmp_path / "nope")]) == 2
  assert "no summary.csv" in capsys.readouterr().err
  rows[0]["episodes_mean"] = str(float(rows[0]["episodes_mean"]) + 1)  # stale: another run's
  results.save_csv(folder / "summary.csv", rows)
  assert cli.main(["table", str(folder)]) == 2
  assert "summary.csv is not that of agents.partial.npz" in capsys.readouterr().err


def test_compare_pairs_two_sweeps_by_seed(tmaze_sweep, tmp_path, capsys):
  """`softdmp compare A B` gives, per configuration both ran, the mean per-seed difference
  A - B of the agents' own-last-quarter metrics with scipy's paired t interval and p-value,
  Holm's correction over the configurations compared (`--methods`), flags each side's agents
  at 0 success or with an untrained module, names the settings the folders differ in, and
  refuses folders of different root seeds, whose seeds are not paired."""
  from scipy import stats as st

  a, b = tmp_path / "a", tmp_path / "b"
  shutil.copytree(tmaze_sweep, a)
  shutil.copytree(tmaze_sweep, b)
  for folder in (a, b):  # sql eta=0's seed 0 never reaches the goal on both sides
    seeds = list(csv.DictReader(open(folder / "seeds.csv")))
    sql0 = [r for r in seeds if r["label"] == "sql eta=0"]
    sql0[0]["success_own_last_quarter"] = "0.0"
    results.save_csv(folder / "seeds.csv", seeds)
  sql0[1]["untrained_module"] = "True"  # and B's seed 1 has a module that never trained
  mine = [r for r in seeds if r["label"] == "DQN"]
  for j, r in enumerate(mine):  # B's DQN agents: a known, uneven shift of their success
    r["success_own_last_quarter"] = str(float(r["success_own_last_quarter"]) - 0.1 - 0.05 * j)
  results.save_csv(b / "seeds.csv", seeds)
  out = tmp_path / "c.md"
  assert cli.main(["compare", str(a), str(b), "--methods", "dqn,sql", "--out", str(out)]) == 0
  rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")
          for line in out.read_text().splitlines() if line.startswith("| ") and "---" not in line}
  assert set(rows) - {"configuration"} == {r["label"] for r in seeds
                                           if r["method"] in ("dqn", "sql")}
  x = [float(r["success_own_last_quarter"]) for r in csv.DictReader(open(a / "seeds.csv"))
       if r["label"] == "DQN"]
  y = [float(r["success_own_last_quarter"]) for r in mine]
  ref = st.ttest_rel(x, y)
  ci = ref.confidence_interval(0.95)
  diff = np.mean(x) - np.mean(y)
  compared = len(rows) - 1  # DQN and the five SQL rows; the others' differences are 0, p 1
  p_holm = min(1.0, compared * ref.pvalue)  # Holm: the smallest of m p-values times m
  assert rows["DQN"][1] == str(len(mine)) and abs(diff - 0.2) < 1e-9
  assert rows["DQN"][2] == (f"{diff:+.2f} [{ci.low:+.2f}, {ci.high:+.2f}] (p {ref.pvalue:.3f}, "
                            f"Holm {p_holm:.3f})")
  assert rows["sql eta=0"][2] == "+0.00 [+0.00, +0.00] (p 1.000, Holm 1.000)"
  zero = sum(float(r["success_own_last_quarter"]) == 0 for r in sql0)
  assert rows["sql eta=0"][-1] == (f"A: {zero} at 0 success; B: {zero} at 0 success, "
                                   "1 untrained |")
  assert "A and B have the same settings" in out.read_text()
  cfg = json.loads((a / "config.json").read_text())
  greedy = json.dumps(cfg["learning"].get("behaviour"))
  cfg["learning"]["behaviour"] = "soft"
  (a / "config.json").write_text(json.dumps(cfg))
  old = json.loads((b / "config.json").read_text())  # B as written before ABSENT_MEANS' keys
  dropped = [old[section].pop(key) for section, keys in ABSENT_MEANS.items()
             for key, value in keys.items() if old[section][key] == value]
  assert len(dropped) >= 6
  (b / "config.json").write_text(json.dumps(old))
  assert cli.main(["compare", str(a), str(b)]) == 0
  said = f'Settings A and B differ in: learning.behaviour ("soft" / {greedy})\n'
  assert said in capsys.readouterr().out
  cfg = json.loads((b / "config.json").read_text())
  cfg["learning"]["seed"] += 1
  (b / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["compare", str(a), str(b)]) == 2
  assert "are not paired" in capsys.readouterr().err
  assert cli.main(["compare", str(a), str(a), "--methods", "dqm"]) == 2
  assert "unknown method 'dqm'" in capsys.readouterr().err


def test_mechanism_table_reads_each_maxpain_configurations_seeds(tmaze_sweep, tmp_path):
  """The mechanism table has one row per MaxPain configuration, none for SQL or DQN, with
  its seeds' mean and range of the share acting from pi+, the mean per-seed V+ / |V-|
  ratios, and sep's routed share over the seeds' window; a seeds.csv without the readings
  is refused with the way to rebuild it."""
  from softdmp_jax.analysis.tables import TableError, mechanism_table
  folder = tmp_path / "tmaze"
  shutil.copytree(tmaze_sweep, folder)
  seeds = list(csv.DictReader(open(folder / "seeds.csv")))
  label = next(r["label"] for r in seeds if r["method"] == "softdmp_sep")
  mine = [r for r in seeds if r["label"] == label]
  mine[0]["acting_plus_frac"] = "0.9"  # the range and mean must follow it
  results.save_csv(folder / "seeds.csv", seeds)
  rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")
          for line in mechanism_table(folder).splitlines()[2:]}
  assert set(rows) == {r["label"] for r in seeds if r["acting_plus_frac"] != ""}
  assert all(not r["label"].startswith(("sql", "DQN")) for r in seeds if r["label"] in rows)
  plus = np.array([float(r["acting_plus_frac"]) for r in mine])
  free = np.mean([float(r["v_plus_free"]) / float(r["v_minus_abs_free"]) for r in mine])
  summary = next(r for r in csv.DictReader(open(folder / "summary.csv")) if r["label"] == label)
  cells = rows[label]
  assert cells[2] == f"{plus.mean():.3f} ({plus.min():.3f}-{plus.max():.3f})" and plus.max() == 0.9
  assert cells[3] == f"{free:.2f}"
  assert cells[6].rstrip(" |") == f"{float(summary['routed_negative_frac_last_quarter']):.3f}"
  for r in seeds:
    del r["window"]
  results.save_csv(folder / "seeds.csv", seeds)
  with pytest.raises(TableError, match="no column 'window'.*softdmp redraw"):
    mechanism_table(folder)


def test_config_keys_come_from_the_settings_dataclasses(capsys):
  """Every settable field of MazeOptions / DeepConfig / TabularConfig is a TOML key with the
  dataclass's default, and a config's values build the same dataclass (issue 16)."""
  import dataclasses

  from softdmp_jax.config import build_spec, schemas
  from softdmp_jax.deep.agent import DeepConfig
  from softdmp_jax.envs.maze_env import MazeOptions
  from softdmp_jax.options import settable
  from softdmp_jax.tabular.learning import TabularConfig

  maze = schemas()["maze_learning"]
  for cls, keys in ((MazeOptions, maze["env"]), (DeepConfig, maze["learning"]),
                    (TabularConfig, schemas()["tabular_learning"]["learning"])):
    for f in settable(cls):
      default = list(f.default) if isinstance(f.default, tuple) else f.default
      assert keys[f.name].default == default, (cls.__name__, f.name)
  assert {"conv", "conv_features", "timestep", "hfov"} <= set(maze["env"]) | set(maze["learning"])
  cfg = load_config("umaze", ["learning.conv='lax'", "learning.conv_features=[8, 4]"])
  dc = build_spec(cfg).learner
  assert dc.conv == "lax" and dc.conv_features == (8, 4) and dc.n_steps == 15_000
  assert dataclasses.replace(dc, conv="auto", conv_features=(16, 16)) == load_spec(
      "umaze").learner
  with pytest.raises(ConfigError, match=r"env.control_period \(0.2\) must be a multiple of "
                     r"env.timestep"):
    load_config("umaze", ["env.timestep=0.03"])
  with pytest.raises(ConfigError, match="learning.conv_features: every element"):
    load_config("umaze", ["learning.conv_features=[8, 0]"])
  assert cli.main(["keys", "maze_learning"]) == 0
  out = capsys.readouterr().out
  assert "conv_features" in out and "goal_reach" in out and "[[run]]" in out and "extends" in out


def test_a_saved_config_without_the_keys_added_since_reads_as_their_earlier_value():
  """A results folder's config.json written before a key existed (spec.ABSENT_MEANS) builds
  the Spec of one that states the value every run without it had; a saved config lacking
  any other key is one ConfigError naming the file and the key."""
  from softdmp_jax.spec import ABSENT_MEANS

  cfg = load_config("umaze_fast_grid", ["env.solver='newton'", "env.solver_loop='while'",
                                        "env.ls_unroll=0", "env.cholesky='library'",
                                        "learning.updates_per_step=1"])
  stated = saved_spec(cfg, "config.json")
  old = {**cfg, **{s: {k: v for k, v in cfg[s].items() if k not in keys}
                   for s, keys in ABSENT_MEANS.items()}}
  assert "solver" not in old["env"] and "first_seed" not in old["learning"]
  read = saved_spec(old, "config.json")
  assert (read.env, read.learner, read.seeds, read.checkpoints) == (
      stated.env, stated.learner, stated.seeds, stated.checkpoints)
  del old["learning"]["n_steps"]
  with pytest.raises(ConfigError, match=r"saved/config.json: lacks 'n_steps'"):
    saved_spec(old, "saved/config.json")


def test_each_agent_is_judged_on_its_own_last_quarter():
  """own_last_quarter averages the last quarter (at least one) of each agent's own recorded
  episodes, min(count, cap) of them; seeds.csv gives every agent's row, with its seed."""
  from conftest import analysis_spec
  from softdmp_jax.analysis.summaries import own_last_quarter, past_record_warning, per_seed_rows

  success = np.array([[0, 0, 0, 0, 1, 1, 1, 1],    # 8 recorded: the last 2
                      [0, 0, 1, 1, 0, 0, 0, 0],    # 3 recorded: the last 1
                      [1, 1, 1, 1, 1, 1, 0, 1]], float)  # 20 finished, 8 recorded: last 2
  count = np.array([8, 3, 20])
  np.testing.assert_array_equal(own_last_quarter(success, count, 8), [1.0, 1.0, 0.5])
  assert np.isnan(own_last_quarter(success[:1], np.array([0]), 8)[0])
  ones = np.ones_like(success)
  per_run = {0: {"success": success, "count": count, "length": ones * 10,
                 "collisions": ones, "updates": np.array([[5, 0], [5, 0], [0, 0]]),
                 "replay_added": np.array([[9, 0], [9, 0], [9, 0]])}}
  runs = [{"label": "SQL 0", "method": "sql", "eta": 0.0}]
  spec = analysis_spec(runs, max_episodes=8, seeds=3, first_seed=4)
  rows = per_seed_rows(spec, per_run)
  assert [r["seed"] for r in rows] == [4, 5, 6]
  assert [r["reached_min_success"] for r in rows] == [True, True, False]
  assert [r["untrained_module"] for r in rows] == [False, False, True]
  assert [r["episodes_recorded"] for r in rows] == [8, 3, 8]
  # goals within each agent's recorded episodes only: the second's 4th slot is past its 3
  assert [r["goal_episodes"] for r in rows] == [4, 1, 7]
  # the third agent's last quarter is over its first 8 of 20 episodes: said, not silent
  warning = past_record_warning(spec, per_run)
  assert warning.startswith("1 agent finished more episodes than learning.max_episodes = 8")
  assert "(SQL 0: 1)" in warning and "up to 20 finished" in warning
  assert past_record_warning(analysis_spec(runs, max_episodes=20, seeds=3), per_run) is None


def test_a_curve_still_rising_in_its_last_quarter_is_flagged():
  """own_last_quarter_rise: an agent's last eighth of its own episodes against its seventh;
  summary.csv flags a configuration whose seeds' rise has an interval above 0."""
  from softdmp_jax.analysis.summaries import diagnostics, own_last_quarter_rise
  from softdmp_jax.spec import Run

  success = np.zeros((3, 16))
  success[0, 14:16] = 1.0                # 16 recorded: episodes 12-13 against 14-15
  success[1, :] = 1.0                    # flat
  success[2, 4:7] = 1.0                  # 7 recorded: too few for two halves
  count = np.array([16, 40, 7])
  np.testing.assert_array_equal(own_last_quarter_rise(success, count, 16)[:2], [1.0, 0.0])
  assert np.isnan(own_last_quarter_rise(success, count, 16)[2])

  def summary_of(success, count=16):
    n = len(success)
    d = {"success": success, "count": np.broadcast_to(count, n), "bumps": np.zeros_like(success),
         "replay_added": np.ones((n, 2)), "updates": np.ones((n, 2), int),
         "value_sum": np.zeros((n, 2, 2)), "value_n": np.ones((n, 2))}
    ones = np.ones_like(success)
    return diagnostics(Run("SQL 0", "sql", eta=0.0), d, ones, ones, 16, slice(12, 16))

  rising = np.zeros((10, 16))
  rising[:, 14:] = 1.0
  rising[0, 12] = 1.0                    # seeds differ, all rising
  assert summary_of(rising)["success_still_rising"] is True
  assert summary_of(rising)["success_rise_own_last_quarter"] == pytest.approx(0.95)
  assert summary_of(np.ones((10, 16)))["success_still_rising"] is False
  assert summary_of(rising)["seeds_past_record"] == 0
  # counts 12..21 against a record of 16: five agents finished episodes it did not keep
  assert summary_of(rising, np.arange(10) + 12)["seeds_past_record"] == 5


def test_claims_get_verdicts_with_their_evidence(tmaze_sweep, tmp_path):
  """claims.csv: each of the paper's Fig 7 claims gets a verdict per maze from bootstrap
  intervals of per-seed differences, and says why the evidence is provisional."""
  from softdmp_jax.analysis.claims import _verdict
  from softdmp_jax.analysis.stats import compare

  rng = np.random.default_rng(0)
  low, high = rng.normal(100, 5, 12), rng.normal(200, 5, 12)
  assert compare(low, high)["outcome"] == "better"
  assert compare(high, low)["outcome"] == "worse"
  assert compare(low, low + rng.normal(0, 5, 12))["outcome"] == "tie"
  # a seed effect shared by both sets hides a small gap unless the seeds are paired
  shared = rng.normal(0, 50, 12)
  a, b = shared + rng.normal(0, 0.5, 12), shared + 5 + rng.normal(0, 0.5, 12)
  assert compare(a, b)["outcome"] == "tie"
  assert compare(a, b, paired=True)["outcome"] == "better"
  a[3] = np.nan  # a pair with a missing value is dropped, not the whole comparison
  assert compare(a, b, paired=True)["outcome"] == "better"
  with pytest.raises(ValueError, match="one value per seed"):
    compare(a, b[:5], paired=True)
  assert _verdict(["better", "better"]) == "supported"
  assert _verdict(["better", "tie"]) == "inconclusive"
  assert _verdict(["better", "worse"]) == "mixed"
  assert _verdict(["worse", "worse", "tie"], need=2) == "contradicted"
  committed = tmaze_sweep
  shutil.copytree(committed, tmp_path / "tmaze")
  assert cli.main(["redraw", str(tmp_path / "tmaze")]) == 0
  rows = list(csv.DictReader(open(tmp_path / "tmaze" / "claims.csv")))
  verdicts = [r for r in rows if r["comparison"] == "VERDICT"]
  assert sorted({r["claim"] for r in verdicts}) == ["1", "2", "3", "4"]
  assert all(r["evidence"].startswith("provisional: 5 seeds") for r in verdicts)
  assert all(r["outcome"] in ("supported", "contradicted", "mixed", "inconclusive")
             for r in verdicts)
  sql0 = next(r for r in verdicts if r["claim"] == "4")
  assert sql0["outcome"] == "contradicted"  # eta = 0 is a random walk: it collides more
  assert len(rows) > len(verdicts)  # every comparison is listed beside its verdict


def _seed_slice(src: pathlib.Path, dst: pathlib.Path, first: int, seeds: int) -> None:
  """A copy of the finished sweep `src` that holds only its seeds first .. first+seeds-1,
  as a run with learning.first_seed=first would have written it."""
  dst.mkdir()
  cfg = json.loads((src / "config.json").read_text())
  total, n_runs = cfg["learning"]["seeds"], len(cfg["run"])
  cfg["learning"].update(seeds=seeds, first_seed=first)
  (dst / "config.json").write_text(json.dumps(cfg))
  shutil.copy(src / "manifest.json", dst / "manifest.json")
  with np.load(src / "agents.npz") as f:
    part = {k: f[k].reshape(n_runs, total, *f[k].shape[1:])[:, first:first + seeds]
            for k in f.files}
  np.savez(dst / "agents.npz", **{k: v.reshape(-1, *v.shape[2:]) for k, v in part.items()})


def test_merge_rebuilds_a_grid_from_its_seed_ranges(tmaze_sweep, tmp_path, capsys):
  """`softdmp merge` of seeds 3..4 and 0..2 of the T-maze grid gives back its
  agents.npz and summary.csv exactly; runs that differ in anything but their seed range,
  ranges that overlap or leave a gap, and unfinished runs are refused with one message."""
  committed = tmaze_sweep
  a, b, out = tmp_path / "a", tmp_path / "b", tmp_path / "merged"
  _seed_slice(committed, a, 0, 3)
  _seed_slice(committed, b, 3, 2)
  assert cli.main(["merge", str(b), str(a), "--out", str(out)]) == 0
  assert (out / "summary.csv").read_bytes() == (committed / "summary.csv").read_bytes()
  with np.load(out / "agents.npz") as m, np.load(committed / "agents.npz") as c:
    assert sorted(m.files) == sorted(c.files)
    for k in c.files:
      np.testing.assert_array_equal(m[k], c[k])
  merged = json.loads((out / "config.json").read_text())["learning"]
  assert (merged["seeds"], merged["first_seed"]) == (5, 0)
  assert cli.main(["merge", str(a), str(b), "--out", str(out)]) == 2
  assert "not empty" in capsys.readouterr().err
  c = tmp_path / "c"
  _seed_slice(committed, c, 2, 3)
  assert cli.main(["merge", str(a), str(c), "--out", str(tmp_path / "x")]) == 2
  assert "overlap" in capsys.readouterr().err
  cfg = json.loads((b / "config.json").read_text())
  # a key added after a run was written has the value that run had: that is the same program
  cfg["learning"]["updates_per_step"] = 1
  (b / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["merge", str(a), str(b), "--out", str(tmp_path / "y")]) == 0
  cfg["learning"]["updates_per_step"] = 2
  (b / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["merge", str(a), str(b), "--out", str(tmp_path / "x")]) == 2
  assert "learning.updates_per_step differs (1 against 2)" in capsys.readouterr().err
  cfg["learning"]["updates_per_step"] = 1
  cfg["learning"]["alpha_minus"] = 0.025
  (b / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["merge", str(a), str(b), "--out", str(tmp_path / "x")]) == 2
  assert "learning.alpha_minus differs" in capsys.readouterr().err
  _seed_slice(committed, tmp_path / "d", 3, 2)  # seeds 3-4 again, with a truncated array
  np.savez(tmp_path / "d" / "agents.npz",
           **{**dict(np.load(tmp_path / "d" / "agents.npz")), "steps": np.zeros(2)})
  assert cli.main(["merge", str(a), str(tmp_path / "d"), "--out", str(tmp_path / "x")]) == 2
  assert "does not hold 17 configurations x 2 seeds (steps)" in capsys.readouterr().err
  (c / "agents.npz").rename(c / "agents.partial.npz")
  assert cli.main(["merge", str(a), str(c), "--out", str(tmp_path / "x")]) == 2
  assert "interrupted run" in capsys.readouterr().err


def _run_slice(src: pathlib.Path, dst: pathlib.Path, runs: slice) -> None:
  """A copy of the finished sweep `src` that holds only the configurations `runs`, as a
  sweep of only those [[run]] entries would have written it."""
  dst.mkdir()
  cfg = json.loads((src / "config.json").read_text())
  seeds, n_runs = cfg["learning"]["seeds"], len(cfg["run"])
  cfg["run"] = cfg["run"][runs]
  (dst / "config.json").write_text(json.dumps(cfg))
  shutil.copy(src / "manifest.json", dst / "manifest.json")
  with np.load(src / "agents.npz") as f:
    np.savez(dst / "agents.npz", **{
        k: f[k].reshape(n_runs, seeds, *f[k].shape[1:])[runs].reshape(-1, *f[k].shape[1:])
        for k in f.files})


def test_merge_joins_configurations_over_one_seed_range(tmaze_sweep, tmp_path, capsys):
  """`softdmp merge` of two sweeps of other configurations over the same seeds (the
  T-maze grid's first 5 configurations and its other 12) gives back its agents,
  summary and claims (the paired comparisons across the two) exactly; other seeds, another
  program or a configuration in both folders are refused with one message."""
  committed = tmaze_sweep
  a, b, out = tmp_path / "a", tmp_path / "b", tmp_path / "merged"
  _run_slice(committed, a, slice(0, 5))
  _run_slice(committed, b, slice(5, None))
  assert cli.main(["merge", str(a), str(b), "--out", str(out)]) == 0
  assert "merged 17 configurations x 5 seeds from 2 runs" in capsys.readouterr().out
  for name in ("summary.csv", "claims.csv", "seeds.csv"):
    assert (out / name).read_bytes() == (committed / name).read_bytes(), name
  with np.load(out / "agents.npz") as m, np.load(committed / "agents.npz") as c:
    for k in c.files:
      np.testing.assert_array_equal(m[k], c[k])
  manifest = json.loads((out / "manifest.json").read_text())
  assert [len(p["runs"]) for p in manifest["merged_from"]] == [5, 12]
  c = tmp_path / "c"  # configurations 5.. over seeds 0-2 only
  _seed_slice(b, c, 0, 3)
  assert cli.main(["merge", str(a), str(c), "--out", str(tmp_path / "x")]) == 2
  assert "learning.seeds differs (5 against 3)" in capsys.readouterr().err
  cfg = json.loads((b / "config.json").read_text())
  cfg["learning"]["gamma"] = 0.95
  (b / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["merge", str(a), str(b), "--out", str(tmp_path / "x")]) == 2
  assert "learning.gamma differs" in capsys.readouterr().err
  d = tmp_path / "d"
  _run_slice(committed, d, slice(4, None))  # configuration 4 is in a as well, same seeds
  assert cli.main(["merge", str(a), str(d), "--out", str(tmp_path / "x")]) == 2
  assert "seed ranges 0..4" in capsys.readouterr().err
  # --seeds: seeds 1..3 of each, from a part that records more episodes (a larger
  # max_episodes keeps the same first episodes): the grid's seeds 1..3
  e = tmp_path / "e"
  _run_slice(committed, e, slice(5, None))
  cfg = json.loads((e / "config.json").read_text())
  cap = cfg["learning"]["max_episodes"]
  cfg["learning"]["max_episodes"] = 2 * cap
  (e / "config.json").write_text(json.dumps(cfg))
  with np.load(e / "agents.npz") as f:
    wide = {k: np.pad(f[k], ((0, 0), (0, cap))) if f[k].ndim == 2 and f[k].shape[1] == cap
            else f[k] for k in f.files}
  np.savez(e / "agents.npz", **wide)
  assert cli.main(["merge", str(a), str(e), "--seeds", "1..3", "--out", str(tmp_path / "s")]) == 0
  # the cut is said, not silent: e's summary would otherwise read as e's own record
  assert (f"{e} records up to {2 * cap} episodes per agent: the merge keeps the first {cap}"
          in capsys.readouterr().out)
  _seed_slice(committed, tmp_path / "ref", 1, 3)
  with np.load(tmp_path / "s" / "agents.npz") as m, np.load(tmp_path / "ref" / "agents.npz") as r:
    for k in r.files:
      np.testing.assert_array_equal(m[k], r[k])
  merged = json.loads((tmp_path / "s" / "config.json").read_text())["learning"]
  assert (merged["seeds"], merged["first_seed"], merged["max_episodes"]) == (3, 1, cap)
  assert cli.main(["merge", str(a), str(e), "--seeds", "3..7", "--out", str(tmp_path / "x")]) == 2
  assert "holds seeds 0..4, not all of 3..7" in capsys.readouterr().err
  assert cli.main(["merge", str(a), str(e), "--seeds", "3-7", "--out", str(tmp_path / "x")]) == 2
  assert "as LO..HI" in capsys.readouterr().err


def test_merge_joins_one_configurations_seeds_across_other_run_lists(tmaze_sweep, tmp_path, capsys):
  """A configuration run beside others for seeds 0-2 and alone, under another experiment
  name, for seeds 3-4 is one five-seed configuration: `--run` picks it (and another) out of
  the T-maze grid's slices and the merge gives back those configurations' agents
  and per-seed rows exactly. Without --run the configurations' seed ranges differ, and an
  unknown label is named; each is one message."""
  committed = tmaze_sweep
  full, a, b, ref = (tmp_path / n for n in ("full", "a", "b", "ref"))
  _run_slice(committed, full, slice(0, 5))
  _seed_slice(full, a, 0, 3)  # configurations 0-4, seeds 0-2
  _run_slice(committed, tmp_path / "b5", slice(2, 4))
  _seed_slice(tmp_path / "b5", b, 3, 2)  # configurations 2-3 alone, seeds 3-4
  cfg = json.loads((b / "config.json").read_text())
  cfg["experiment"]["name"] = "tmaze_seeds3to4"
  (b / "config.json").write_text(json.dumps(cfg))
  labels = [r["label"] for r in cfg["run"]]
  out = tmp_path / "merged"
  args = ["merge", str(a), str(b), "--run", labels[0], "--run", labels[1], "--out", str(out)]
  assert cli.main(args) == 0
  assert "merged 2 configurations x 5 seeds from 2 runs (seeds 0..4)" in capsys.readouterr().out
  _run_slice(committed, ref, slice(2, 4))
  with np.load(out / "agents.npz") as m, np.load(ref / "agents.npz") as r:
    assert sorted(m.files) == sorted(r.files)
    for k in r.files:
      np.testing.assert_array_equal(m[k], r[k])
  mine = list(csv.DictReader(open(out / "seeds.csv")))
  assert len(mine) == 10 and {r["label"] for r in mine} == set(labels)
  manifest = json.loads((out / "manifest.json").read_text())
  assert [p["runs"] for p in manifest["merged_from"]] == [labels, labels]
  assert cli.main(["merge", str(a), str(b), "--out", str(tmp_path / "x")]) == 2
  assert "learning.seeds differs (3 against 5)" in capsys.readouterr().err
  assert cli.main(["merge", str(a), str(b), "--run", "SQL 7", "--out", str(tmp_path / "x")]) == 2
  assert "--run 'SQL 7': no such configuration" in capsys.readouterr().err


def test_seed_ranges_and_method_selection(capsys):
  """learning.first_seed=5 gives seeds 5.. the keys a larger grid gives them (so a later
  run adds seeds); --methods keeps only those methods' configurations, checked by name."""
  import jax

  from softdmp_jax.random import sweep_seed_keys
  from softdmp_jax.spec import Seeds

  ten = jax.random.key_data(sweep_seed_keys(Seeds(10, root=3)))
  later = jax.random.key_data(sweep_seed_keys(Seeds(4, root=3, first=5)))
  np.testing.assert_array_equal(ten[5:9], later)
  assert not np.array_equal(ten[:4], later)
  cfg = load_config("umaze", ["learning.first_seed=5"], methods=["dmp", "softdmp_sep"])
  assert cfg["learning"]["first_seed"] == 5
  assert {r["method"] for r in cfg["run"]} == {"dmp", "softdmp_sep"} and len(cfg["run"]) == 6
  assert cli.main(["sweep", "umaze", "--methods", "dmp,maxpain", "--dry-run"]) == 2
  assert "unknown method 'maxpain'" in capsys.readouterr().err
  assert cli.main(["sweep", "umaze", "--set", "learning.first_seed=-1", "--dry-run"]) == 2
  assert "first_seed: must be >= 0" in capsys.readouterr().err


def test_claims_name_the_methods_a_sweep_left_out(tmaze_sweep):
  """A sweep of some methods only (--methods) gets claim 1's verdict marked provisional,
  naming the methods it lacks, not a verdict that reads as if DQN and SQL had been run."""
  from softdmp_jax.analysis import report

  committed = tmaze_sweep
  cfg = json.loads((committed / "config.json").read_text())
  seeds = cfg["learning"]["seeds"]
  with np.load(committed / "agents.npz") as f:
    agents = {k: f[k] for k in f.files if k != "labels"}
  keep = [i for i, r in enumerate(cfg["run"]) if r["method"] in ("dmp", "softdmp_one")]
  full = saved_spec(cfg, "config.json")
  spec = dataclasses.replace(full, runs=tuple(full.runs[i] for i in keep))
  per_run = report.split_runs(agents, seeds, keep)
  rows, _ = report.summarize(spec, per_run)
  verdicts = {r["claim"]: r for r in report.claims(spec, per_run, rows, "tmaze")
              if r["comparison"] == "VERDICT"}
  assert verdicts[1]["evidence"].startswith("provisional: dqn, sql, softdmp_sep not in this sweep")
  # nothing to compare for claim 2: it names what is missing, not "0 seeds"
  assert verdicts[2]["outcome"] == "no data"
  assert verdicts[2]["evidence"] == "no data: softdmp_sep not in this sweep"
  # claim 3 of a sweep that ran only one eta of a method: the paper's eta is not "the best"
  runs = json.loads((committed / "config.json").read_text())["run"]
  paper_eta = [i for i, r in enumerate(runs)
               if r["method"] == "softdmp_one" and r["eta_plus"] == 10.0]  # the paper's T-maze
  spec1 = dataclasses.replace(full, runs=tuple(full.runs[i] for i in paper_eta))
  per_run1 = report.split_runs(agents, seeds, paper_eta)
  rows1, _ = report.summarize(spec1, per_run1)
  best_eta = [r for r in report.claims(spec1, per_run1, rows1, "tmaze")
              if r["claim"] == 3 and r["comparison"] == "VERDICT"]
  assert len(best_eta) == 1 and best_eta[0]["outcome"] == "no data"
  assert "the only eta of this method" in best_eta[0]["detail"]


def test_claims_compare_two_configurations_over_the_episodes_both_have():
  """A configuration that finishes more episodes in its budget of steps is not judged on
  later ones: two configurations with the same per-episode record, one with twice the
  episodes, tie on both metrics over the episodes both have. A run stopped before its budget
  gets provisional verdicts that say where it stopped."""
  from conftest import analysis_spec
  from softdmp_jax.analysis import report

  seeds, cap = 10, 200
  rng = np.random.default_rng(1)
  falling = np.linspace(100, 1, cap)[None] + rng.normal(0, 1, (seeds, cap))  # [seeds, cap]
  def agents(count):
    return {"length": falling * 3, "collisions": falling, "ret": -falling,
            "success": np.zeros((seeds, cap)), "bumps": falling,
            "count": np.full(seeds, count)}
  spec = analysis_spec([{"label": "SQL 0", "method": "sql", "eta": 0.0},
                        {"label": "DQN", "method": "dqn", "eta": float("inf")}], cap, seeds)
  per_run = {0: agents(200), 1: agents(100)}  # SQL 0 finished twice DQN's episodes
  rows, _ = report.summarize(spec, per_run)
  assert rows[0]["collisions_mean"] < 0.7 * rows[1]["collisions_mean"]  # each over its own
  vs_dqn = [r for r in report.claims(spec, per_run, rows, "umaze")
            if r["comparison"] in ("sql best vs dqn", "sql eta=0 vs dqn")]
  assert len(vs_dqn) == 3
  assert all(r["episodes"] == 100 and r["outcome"] == "tie" for r in vs_dqn)
  # a run stopped before its budget is judged on agents that are not the trained ones
  stopped = [r["evidence"] for r in report.claims(spec, per_run, rows, "umaze",
                                                  stopped="interrupted at step 5 of 10")
             if r["comparison"] == "VERDICT" and r["outcome"] != "no data"]
  assert stopped and all(e.startswith("provisional: ") and "interrupted at step 5 of 10" in e
                         for e in stopped)
  assert not any("interrupted" in r["evidence"] for r in report.claims(spec, per_run, rows, "umaze")
                 if r["comparison"] == "VERDICT")


def test_claims_judge_learning_by_each_agents_own_last_quarter():
  """Whether a best method learnt the task (the 80% criterion behind `final`) is read over each
  agent's own last quarter, summary.csv's success_own_last_quarter, not over the episodes every
  seed has: one seed that finishes few episodes does not pull the window back to the start."""
  from conftest import analysis_spec
  from softdmp_jax.analysis import report

  seeds, cap = 10, 200
  learnt = np.repeat((np.arange(cap) >= 100)[None].astype(float), seeds, 0)  # found it at 100
  count = np.full(seeds, cap)
  count[3] = 40  # a slow seed: the episodes all ten have are 40, all before episode 100
  d = {"length": np.full((seeds, cap), 50.0), "collisions": np.ones((seeds, cap)),
       "ret": np.zeros((seeds, cap)), "success": learnt, "bumps": np.ones((seeds, cap)),
       "count": count}
  spec = analysis_spec([{"label": "SQL 0", "method": "sql", "eta": 0.0},
                        {"label": "DQN", "method": "dqn", "eta": float("inf")}], cap, seeds)
  def verdict(per_run):
    rows, _ = report.summarize(spec, per_run)
    return next(r for r in report.claims(spec, per_run, rows, "umaze")
                if r["claim"] == 4 and r["comparison"] == "VERDICT")["evidence"]
  assert "success" not in verdict({0: d, 1: d})  # 9 of 10 agents end at 1.0: mean 0.9
  forgot = {**d, "success": 1.0 - learnt, "count": np.full(seeds, cap)}  # lost it at 100
  assert "best own-last-quarter success 0.00 (< 0.8)" in verdict({0: forgot, 1: forgot})


def test_the_preregistered_grids_are_the_papers_17_configurations_on_held_out_seeds():
  """sweeps/fig7/: every grid runs the paper's 17 configurations, 10 seeds each, from a root
  seed that no probe used (analysis.claims.PROBE_ROOT_SEEDS), one acting reading per grid."""
  from softdmp_jax.analysis.claims import PROBE_ROOT_SEEDS

  grids = {p.stem: load_config(p) for p in (SWEEP_DIR / "fig7").glob("*.toml")}
  assert sorted(grids) == ["fast_three_room", "fast_tmaze", "fast_umaze", "fast_umaze_soft",
                           "paper_three_room", "paper_tmaze", "paper_umaze",
                           "paper_umaze_gamma09"]
  etas = {"sql": {1e4, 1e3, 100.0, 10.0, 0.0}, "softdmp_one": {1e4, 1e3, 100.0, 10.0, 0.0},
          "softdmp_sep": {1e4, 1e3, 100.0, 10.0, 0.0}}
  for name, cfg in grids.items():
    runs = cfg["run"]
    assert len(runs) == 17, name
    assert sorted(r["method"] for r in runs if r["method"] in ("dqn", "dmp")) == ["dmp", "dqn"]
    for method, want in etas.items():
      got = {r["eta"] if method == "sql" else r["eta_plus"] for r in runs if r["method"] == method}
      assert got == want, (name, method)
      assert all(r["eta_minus"] == -r["eta_plus"] for r in runs if r["method"] == method
                 and method != "sql")
    assert cfg["learning"]["seeds"] >= 10 and cfg["learning"]["seed"] not in PROBE_ROOT_SEEDS
    assert len({r["behaviour"] or cfg["learning"]["behaviour"] for r in runs}) == 1, name
  assert grids["fast_umaze_soft"]["learning"]["behaviour"] == "soft"
  # the soft grid is the greedy one (its runs too) but for the reading and the physics preset
  differ = results.config_differences(grids["fast_umaze_soft"], grids["fast_umaze"])
  assert [path for path, _, _ in differ] == ["env.cholesky", "env.solver_loop",
                                             "experiment.description", "experiment.name",
                                             "learning.behaviour"]
  assert {c["env"]["maze"] for c in grids.values()} == {"umaze", "tmaze", "three_room"}
  # the paper's task: its speed and period, gamma 0.99 for DQN, SQL and Q+ but in the record
  paper = {k: c for k, c in grids.items() if k.startswith("paper_")}
  assert {c["env"]["maze"] for c in paper.values()} == {"umaze", "tmaze", "three_room"}
  for name, cfg in paper.items():
    assert (cfg["env"]["linear_velocity"], cfg["env"]["control_period"]) == (0.15, 0.2), name
    assert cfg["learning"]["robots"] * cfg["learning"]["n_steps"] >= 1_000_000, name
    assert cfg["learning"]["gamma_plus"] == 0.99, name
    assert cfg["learning"]["gamma"] == (0.9 if name == "paper_umaze_gamma09" else 0.99), name


def test_merge_joins_the_agents_parameters(tmaze_sweep, tmp_path, capsys):
  """params.npz merges agent by agent as agents.npz does (each configuration's seed ranges
  in seed order); where a part has none, the merge has none, says so and still succeeds."""
  from softdmp_jax import results

  cfg = json.loads((tmaze_sweep / "config.json").read_text())
  runs, seeds = len(cfg["run"]), cfg["learning"]["seeds"]
  leaf = np.arange(runs * seeds * 2 * 3, dtype=np.float32).reshape(runs * seeds, 2, 3)
  name = results.PARAMS_PREFIX + "params/Dense_0/bias"
  a, b = tmp_path / "a", tmp_path / "b"
  for folder, lo, n in ((a, 0, 3), (b, 3, 2)):
    _seed_slice(tmaze_sweep, folder, lo, n)
    part = leaf.reshape(runs, seeds, 2, 3)[:, lo:lo + n].reshape(-1, 2, 3)
    results.save_npz(folder / "params.npz", **{name: part})
  assert cli.main(["merge", str(b), str(a), "--out", str(tmp_path / "m")]) == 0
  with np.load(tmp_path / "m" / "params.npz") as f:
    assert f.files == [name]
    np.testing.assert_array_equal(f[name], leaf)
  with np.load(tmp_path / "m" / "agents.npz") as f:
    assert name not in f.files
  assert "params.npz" not in capsys.readouterr().out
  (b / "params.npz").unlink()
  assert cli.main(["merge", str(b), str(a), "--out", str(tmp_path / "m2")]) == 0
  assert not (tmp_path / "m2" / "params.npz").exists()
  assert (f"note: {b} has no params.npz of every agent, so the merged folder keeps no agent's "
          "parameters") in capsys.readouterr().out
  # a file that keeps only the report's agents (keep_params) does not merge either
  assert results.keep_params(a / "params.npz", [4, 1, 4]) == [1, 4]
  with np.load(a / "params.npz") as f:
    assert results.params_rows(f) == {1: 0, 4: 1}
    np.testing.assert_array_equal(f[name], leaf.reshape(runs, seeds, 2, 3)[:, :3]
                                  .reshape(-1, 2, 3)[[1, 4]])
  with pytest.raises(ValueError, match=r"does not hold agents \[0\]"):
    results.keep_params(a / "params.npz", [0, 1])
  results.save_npz(b / "params.npz", **{name: leaf.reshape(runs, seeds, 2, 3)[:, 3:]
                                        .reshape(-1, 2, 3)})
  assert cli.main(["merge", str(b), str(a), "--out", str(tmp_path / "m3")]) == 0
  assert not (tmp_path / "m3" / "params.npz").exists()


def test_the_report_animates_the_best_and_the_best_softdmp_median_seed():
  """report_agents: the highest mean own-last-quarter success (ties: shorter steps), its
  lower-median seed by step length, and the best softDMP's where the best is not one."""
  from softdmp_jax.analysis.summaries import report_agents

  def rows(label, method, success, lengths):
    return [{"label": label, "method": method, "seed": j, "success_own_last_quarter": success,
             "step_length_own_last_quarter": n} for j, n in enumerate(lengths)]
  seed_rows = (rows("DQN", "dqn", 0.9, [50, 40, 60, 30]) + rows("SQL 0", "sql", 0.95,
               [80, 20, 50, 70]) + rows("one", "softdmp_one", 0.95, [90, 90, 90, 90])
               + rows("sep", "softdmp_sep", 0.5, [10, 10, 10, 10]))
  assert report_agents(seed_rows) == [
      {"label": "SQL 0", "seed": 2, "why": "best configuration"},  # 50 of 20, 50, 70, 80
      {"label": "one", "seed": 1, "why": "best softDMP"}]  # ties at 90: the lower seeds first
  best_is_soft = [dict(r, success_own_last_quarter=1.0) if r["label"] == "sep" else r
                  for r in seed_rows]
  assert report_agents(best_is_soft) == [{"label": "sep", "seed": 1, "why": "best configuration"}]
  with pytest.raises(ValueError, match="no agents"):
    report_agents([])


@pytest.mark.parametrize("configs,overrides,fragment", [
    (["smoke_maze"], ["env.impl='warp'", "env.warp_robots=2"],
     "14 robots in one call exceed env.warp_robots (2)"),
    (["umaze_fast_grid", "tmaze_fast_grid"], ["env.impl='warp'"],
     'impl = "warp" steps one maze per env'),
])
def test_a_batch_warp_cannot_step_is_one_message(tmp_path, capsys, configs, overrides,
                                                   fragment):
  """MuJoCo Warp shares one contact buffer among a call's robots and one model among its
  mazes: a grid it cannot step stops at the prepare stage, before anything compiles."""
  args = [a for o in overrides for a in ("--set", o)]
  code = cli.main(["sweep", *configs, *args, "--out", str(tmp_path)])
  err = capsys.readouterr().err
  assert code == 2 and fragment in err and err.count("\n") == 1
  assert not any(tmp_path.iterdir())
