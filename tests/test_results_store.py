"""The results store (``benchmarks/results/store.jsonl``) and the report rendered from it (``benchmarks/report.py``):
every row has the schema, every shipped preset has current rows, the generated pages, figure and presets.toml figures
agree with the store, and the check catches a tampered copy."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import report  # noqa: E402
import results_io  # noqa: E402
import results_store  # noqa: E402

from marl_trl.presets import PRESETS  # noqa: E402

ROWS = results_store.read()


@pytest.fixture
def copies(tmp_path):
    """The store, the docs/results pages and presets.toml copied to ``tmp_path``: what a check may tamper with."""
    shutil.copy(results_store.STORE, tmp_path / "store.jsonl")
    shutil.copytree(report.DOCS, tmp_path / "docs")
    shutil.copy(report.PRESETS_TOML, tmp_path / "presets.toml")
    return {"store_path": tmp_path / "store.jsonl", "docs": tmp_path / "docs", "readme": None,
            "presets_toml": tmp_path / "presets.toml"}


def test_every_store_row_has_the_schema():
    assert len(ROWS) > 900
    problems = [(i, results_store.validate(r)) for i, r in enumerate(ROWS) if results_store.validate(r)]
    assert not problems, problems[:5]
    assert all(list(r) == list(results_store.FIELDS) for r in ROWS)  # one field order: diffs stay readable
    names = {p.name for p in PRESETS}
    assert {r["preset"] for r in ROWS if r["current"]} - {None} <= names  # a current row's preset is a shipped one
    # (a superseded row keeps the name of the preset it ran, which may have been retired since)


@pytest.mark.parametrize("preset", PRESETS, ids=lambda p: p.name)
def test_every_shipped_preset_has_current_rows_one_per_seed(preset):
    rows = [r for r in ROWS if r["preset"] == preset.name and r["current"]]
    seeds = [r["seed"] for r in rows]
    assert len(rows) >= 3 and len(set(seeds)) == len(seeds), seeds
    assert all(r["score"] is not None and r["wall_s"] and r["command"] for r in rows)
    assert all(r["algorithm"] == preset.algorithm for r in rows)


def test_report_check_passes_the_pages_figure_and_presets_toml_agree_with_the_store():
    assert report.check(readme=None) == []


def test_presets_toml_figures_carry_the_stores_iqm_interval_and_seeds():
    for e in report.preset_stats(ROWS):
        s = e["stats"]
        figure = e["preset"].result["figure"]
        head = f"{report.preset_metric(e['preset'])} IQM {s['iqm']:.3f} [95% CI {s['ci_low']:.3f}, {s['ci_high']:.3f}] "
        assert figure.startswith(head + f"over {len(e['seeds'])} seeds"), figure
    table = report.readme_table(ROWS)
    assert sum(line.startswith("| ") for line in table.splitlines()) == len(PRESETS) + 1  # the header, one per preset
    assert "| mappo-navigation-observe_agents | mappo | navigation (observe_agents=True) | **0.908** [0.893, 0.915] |" \
        in table


@pytest.mark.parametrize("tamper", ["figure", "seed count", "page", "store", "figure png", "stray page", "curve",
                                    "curves png", "compatibility"])
def test_the_check_fails_on_a_tampered_copy(copies, tamper):
    assert report.check(**copies) == []
    if tamper in ("figure", "seed count"):
        text = copies["presets_toml"].read_text()
        old, new = ("IQM 0.908 [95% CI 0.893", "IQM 0.909 [95% CI 0.893") if tamper == "figure" else (
            "0.893, 0.915] over 5 seeds", "0.893, 0.915] over 4 seeds")
        copies["presets_toml"].write_text(text.replace(old, new, 1))
        expected = "presets.toml"
    elif tamper == "page":
        page = copies["docs"] / "presets.md"
        page.write_text(page.read_text().replace("| 0.9128 |", "| 0.9129 |", 1))
        expected = "presets.md"
    elif tamper == "store":  # a score changed in the store: the pages, figure and presets.toml no longer agree
        rows = results_store.read(copies["store_path"])
        row = next(r for r in rows if r["preset"] == "mappo-navigation" and r["current"])
        row["score"] += 0.01
        results_store.write(rows, copies["store_path"])
        expected = "index.md"
    elif tamper == "figure png":
        shutil.copy(copies["docs"] / "figures" / "communication_attention.png", copies["docs"] / report.FIGURE)
        expected = "preset_scores.png"
    elif tamper == "curve":  # one seed's learning curve changed: its benchmark's curves figure is out of date
        rows = results_store.read(copies["store_path"])
        row = next(r for r in rows if r["benchmark"] == "preset_variants" and r["current"]
                   and r["extra"].get("label") == "qmix-hyper2")
        row["extra"]["curve"][3] += 0.05
        results_store.write(rows, copies["store_path"])
        expected = "curves_preset_variants.png"
    elif tamper == "curves png":
        shutil.copy(copies["docs"] / report.FIGURE, copies["docs"] / report.curve_figure("actor_critic"))
        expected = "curves_actor_critic.png"
    elif tamper == "compatibility":
        page = copies["docs"] / "compatibility.md"
        page.write_text(page.read_text().replace("| ours: navigation | ✓ |", "| ours: navigation | refused |", 1))
        expected = "compatibility.md"
    else:
        (copies["docs"] / "old_benchmark.md").write_text("# a page no store row renders\n")
        expected = "old_benchmark.md"
    problems = report.check(**copies)
    assert problems and any(expected in p for p in problems), problems


def test_write_regenerates_what_the_check_compares(copies):
    (copies["docs"] / "index.md").unlink()
    text = copies["presets_toml"].read_text()
    copies["presets_toml"].write_text(text.replace("IQM 0.908 [95% CI 0.893, 0.915]", "IQM 0.5 [95% CI 0.1, 0.9]"))
    done = report.write(**copies)
    assert any("index.md" in d for d in done) and any("presets.toml" in d for d in done)
    assert report.check(**copies) == [] and copies["presets_toml"].read_text() == text


def test_readme_block_is_replaced_between_the_markers_only(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{report.MARKERS[0]}\nstale\n{report.MARKERS[1]}\nafter\n")
    messages: list[str] = []
    assert report.check_readme(readme, ROWS, messages) and not messages
    report.write(results_store.STORE, tmp_path / "docs", readme, Path(shutil.copy(report.PRESETS_TOML, tmp_path)))
    text = readme.read_text()
    assert text.startswith("# title\n\nbefore\n") and text.endswith(f"{report.MARKERS[1]}\nafter\n")
    assert report.readme_table(ROWS) in text and report.check_readme(readme, ROWS) == []
    readme.write_text("# no markers\n")
    assert report.check_readme(readme, ROWS, messages) == [] and "markers" in messages[0]


def test_the_readme_results_block_agrees_with_the_store():
    text = report.README.read_text()
    if report.readme_text(text, ROWS) is None:
        pytest.skip(f"README.md has no {report.MARKERS[0]} / {report.MARKERS[1]} markers yet")
    assert report.check_readme(report.README, ROWS) == [], "run python benchmarks/report.py --write"


def test_writers_add_schema_rows_that_supersede_the_same_measurement(tmp_path):
    path = tmp_path / "store.jsonl"
    results_io.save("demo", {"machine": results_io.machine(), "note": "n", "rows": [{"label": "a", "seed": 0,
                                                                                     "score": 0.5}]}, out=tmp_path)
    results_io.save("demo", {"rows": [{"label": "a", "seed": 0, "score": 0.5}, {"label": "b", "seed": 0}]},
                    out=tmp_path)  # a table saved again after its next run: only the new row is added
    assert [r["extra"]["label"] for r in results_store.read(path)] == ["a", "b"]
    results_io.append_line(tmp_path / "demo.jsonl", {"label": "a", "seed": 0, "score": 0.6, "threads": 2})
    rows = results_store.read(path)
    assert [(r["extra"]["label"], r["score"], r["current"]) for r in rows] == [("a", 0.5, False), ("b", None, True),
                                                                              ("a", 0.6, True)]
    assert all(results_store.validate(r) == [] for r in rows)
    last = rows[-1]
    assert last["torch_threads"] == 2 and last["cpu"] and last["versions"]["torch"] and last["date"]
    assert last["command"].startswith("python ") and last["cpu_capability"]
    # a preset's run supersedes that preset's earlier run of the seed, whatever benchmark measured it
    name = PRESETS[0].name
    results_io.add_run("presets", {"preset": name, "seed": 0, "score": 0.1}, preset=name, out=tmp_path)
    results_io.add_run("preset_variants", {"preset": name, "seed": 0, "score": 0.2, "kw": {}}, preset=name,
                       out=tmp_path)
    mine = [r for r in results_store.read(path) if r["preset"] == name]
    assert [(r["benchmark"], r["current"]) for r in mine] == [("presets", False), ("preset_variants", True)]
    assert "base_preset" not in mine[-1]["extra"]


def test_a_variant_measures_its_preset_only_with_the_presets_own_settings():
    p = next(p for p in PRESETS if p.name == "masac-navigation-continuous-observe_agents")
    assert results_store.measures_preset(p.name, {"total_frames": 500_000, "updates_per_batch": 12}, 500_000)
    assert not results_store.measures_preset(p.name, {"updates_per_batch": 15})
    assert not results_store.measures_preset(p.name, {}, frames=400_000)
    assert not results_store.measures_preset(None, {})
    parsed = results_store.parse_machine("AMD EPYC (AVX512), 2 cores, Python 3.11.7, numpy 2.4.6, torch 2.13.0+cpu")
    assert parsed == {"cpu": "AMD EPYC, 2 cores", "cpu_capability": "AVX512",
                      "versions": {"python": "3.11.7", "numpy": "2.4.6", "torch": "2.13.0+cpu"}}
    assert json.loads(results_store.dumps(results_store.make_row("x", {"seed": 1}, live=False)))["seed"] == 1


def test_adopting_a_variant_makes_its_rows_the_presets_runs_only_when_the_preset_ships_its_settings(tmp_path):
    p = next(p for p in PRESETS if p.name == "masac-navigation-continuous-observe_agents")
    frames = p.settings["total_frames"]
    path = tmp_path / "store.jsonl"
    for seed in (0, 1):
        results_io.add_run("presets", {"seed": seed, "score": 0.1, "frames": frames}, preset=p.name, out=tmp_path)
    for label, kw in (("same", {"updates_per_batch": p.settings["updates_per_batch"]}),
                      ("other", {"updates_per_batch": 99})):
        results_io.add_run("preset_variants", {"preset": p.name, "label": label, "kw": kw, "seed": 0, "score": 0.3,
                                               "frames": frames}, out=tmp_path)
    with pytest.raises(ValueError, match="not preset"):
        results_store.adopt_in_store(p.name, "other", path)
    with pytest.raises(ValueError, match="no current"):
        results_store.adopt_in_store(p.name, "missing", path)
    assert [r["seed"] for r in results_store.adopt_in_store(p.name, "same", path)] == [0]
    rows = results_store.read(path)
    mine = sorted(((r["benchmark"], r["seed"], r["score"]) for r in results_store.current(rows)
                   if r["preset"] == p.name), key=str)
    assert mine == [("preset_variants", 0, 0.3), ("presets", 1, 0.1)]  # seed 0's preset run is superseded
    other = next(r for r in rows if r["extra"].get("label") == "other")
    assert other["current"] and other["preset"] is None and other["extra"]["base_preset"] == p.name


def test_the_gallery_page_is_generated_from_the_store():
    import preset_gifs

    assert preset_gifs.PAGE.read_text() == preset_gifs.page(ROWS), "run python benchmarks/preset_gifs.py --page-only"
    drawn = {r["extra"]["base_preset"]: r for r in results_store.current(ROWS, preset_gifs.NAME)}
    with_gif = {p.name for p in PRESETS if (preset_gifs.FIGURES / f"{p.name}.gif").exists()}
    assert with_gif <= set(drawn), f"GIFs without their run's row: {sorted(with_gif - set(drawn))}"
    assert all(r["preset"] is None for r in drawn.values())  # a gallery row never supersedes a preset's seed row
    name = sorted(with_gif)[0]
    tampered = [{**r, "score": r["score"] + 0.5} if r is drawn[name] else r for r in ROWS]
    assert preset_gifs.page(tampered) != preset_gifs.page(ROWS)  # the captions are the rows' figures


def test_published_figures_name_our_tasks_and_algorithms_and_pair_with_our_presets(tmp_path):
    import tomllib

    import marl_trl

    data = tomllib.loads(report.PUBLISHED.read_text())
    for f in data["figures"]:
        src = data["sources"][f["source"]]
        marl_trl.envs.resolve_name(f["env"])  # a registered task id (raises on an unknown one)
        assert f["algorithm"] in marl_trl.list_algorithms()
        assert f["tables"] and {t["kind"] for t in f["tables"]} <= set(src["kinds"])
    page = report.published_page(ROWS)
    assert page.count("\n| Foraging-") == len(data["figures"])
    # a figure whose task has a preset of ours shows that preset's IQM; one made up for a task without one does not
    mappo = next(e for e in report.preset_stats(ROWS) if e["preset"].name == "mappo-Foraging-8x8-2p-2f-coop")
    assert f"**{mappo['stats']['iqm']:.3f}**" in page
    # a task whose only preset sets env arguments of its own shows it, named with those arguments
    masked = next(x for x in page.splitlines() if x.startswith("| Foraging-10x10-3p-3f-v3 | qmix |"))
    assert ("| qmix-Foraging-10x10-3p-3f-masked-last-action (env arguments `mask_invalid_actions=True`, "
            "`observe_last_action=True`) |") in masked
    extra = tmp_path / "published.toml"
    extra.write_text(report.PUBLISHED.read_text() + '\n[[figures]]\nsource = "epymarl"\nenv = "Foraging-5x5-2p-1f-v3"'
                     '\nalgorithm = "vdn"\ntables = [{ kind = "maximum", value = "0.50 ± 0.01" }]\n')
    line = next(x for x in report.published_page(ROWS, extra).splitlines() if "Foraging-5x5-2p-1f-v3" in x)
    assert line.endswith("| 0.50 ± 0.01 | — | — | — | no preset | — |")  # — : no planner row for the task
    # the scripted planner's figure on the same task, from its lbf_planner row (the random policy's is not shown)
    ref = {"benchmark": "lbf_planner", "algorithm": None, "env": "Foraging-5x5-2p-1f-v3", "env_kwargs": {},
           "preset": None, "seed": 1000003, "frames": None, "current": True}
    with_ref = ROWS + [{**ref, "return": 0.9, "extra": {"policy": "planner", "solved": 0.8}},
                       {**ref, "return": 0.1, "extra": {"policy": "random", "solved": 0.0}}]
    line = next(x for x in report.published_page(with_ref, extra).splitlines() if "Foraging-5x5-2p-1f-v3" in x)
    assert line.endswith("| no preset | 0.900 (solves 0.800) |")
    # a task measured without a preset shows the mean of its runs at their largest budget, and their sampled mean
    run = {"benchmark": "tasks_without_presets", "algorithm": "vdn", "env": "Foraging-5x5-2p-1f-v3", "env_kwargs": {},
           "preset": None, "current": True, "extra": {"settings_from": "p", "team_return_sampled": 0.4}}
    measured = ROWS + [{**run, "seed": 0, "frames": 100, "score": 0.2}, {**run, "seed": 0, "frames": 200, "score": 0.3},
                       {**run, "seed": 1, "frames": 200, "score": 0.5}]
    line = next(x for x in report.published_page(measured, extra).splitlines() if "Foraging-5x5-2p-1f-v3" in x)
    assert "| 0.400 (seeds 0, 1, 200 frames, settings of p) | 0.400 (seed mean) | no preset; [measured" in line


@pytest.mark.parametrize("command,seed,expected", [
    # the seed of --seeds, not a later argument of the same value
    ("python benchmarks/presets.py --only p --seeds 1 --threads 1 --note 'on 1 core'", 1,
     "python benchmarks/presets.py --only p --seeds <seed> --threads 1 --note 'on 1 core'"),
    ("python x.py --seed 2 --threads 2", 2, "python x.py --seed <seed> --threads 2"),
    ("python coma_navigation.py label coma '{}' 3", 3, "python coma_navigation.py label coma '{}' <seed>"),  # last
    ("python x.py --seeds 0 1 --threads 1", 1, "python x.py --seeds 0 <seed> --threads 1"),  # not the flag's first
    ("python x.py --threads 1", 4, "python x.py --threads 1"),  # no such argument: unchanged
])
def test_a_runs_seed_argument_is_written_as_a_placeholder(command, seed, expected):
    assert report._seed_as_placeholder(command, seed) == expected


def test_score_fields_by_metric():
    """A row's score: the team return (agents summed) on LBF, the win rate on SMAX, nothing on an oracle env; a
    stochastic actor is also scored sampled, on the same held-out episodes."""
    import marl_trl
    from marl_trl.evaluation.protocol import heldout_evaluation
    from marl_trl.nn import make_ppo_actor, make_q_policy

    lbf = "Foraging-5x5-2p-1f-v3"
    greedy, _ = make_q_policy(marl_trl.make_env(lbf), "agents", marl_trl.default_config("qmix", hidden_sizes=(8,)))
    row = results_io.score_fields(greedy, lbf, {}, {"mean": 0.25, "random": 0.125})
    assert row == {"score": 0.5, "team_random": 0.25, "team_players": 2}  # no sampled score for a greedy Q-policy
    smax = results_io.score_fields(greedy, "smax", {"map_name": "3m"}, {"win_rate": 0.75, "random_win_rate": 0.0})
    assert smax == {"score": 0.75, "random_win_rate": 0.0}
    assert results_io.score_fields(greedy, "navigation", {}, {"mean": 1.0, "random": 0.0}) == {}
    actor = make_ppo_actor(marl_trl.make_env(lbf), "agents", marl_trl.default_config("mappo", hidden_sizes=(8,)))
    row = results_io.score_fields(actor, lbf, {}, {"mean": 0.25, "random": 0.125})
    sampled = heldout_evaluation(actor, lbf, {}, exploration="random")
    assert row[results_io.SAMPLED_FIELD["team-return"]] == pytest.approx(2 * sampled["mean"])


def test_a_benchmark_page_summarises_configurations_over_seeds():
    """Four seeds of one configuration: one line with their IQM (the mean of the middle two), its interval, the mean
    and the range; two seeds, or a seed measured twice: no line (the rows stay in the page's tables)."""
    base = next(r for r in ROWS if r["benchmark"] == "tasks_without_presets" and r["score"] is not None)

    def row(seed, score, algorithm="qmix"):
        return {**base, "algorithm": algorithm, "seed": seed, "score": score, "frames": 1000, "preset": None,
                "extra": {"label": "x"}}

    lines = report.seed_summary([row(0, 0.2), row(1, 0.4), row(2, 0.9), row(3, 0.1), row(0, 0.5, "vdn"),
                                 row(1, 0.5, "vdn")])
    body = [ln for ln in lines if ln.startswith("| qmix") or ln.startswith("| vdn")]
    assert len(body) == 1 and body[0].startswith("| qmix |") and "| 0-3 | 0.300 [" in body[0], body
    assert body[0].endswith("| 0.400 | 0.100–0.900 |"), body
    assert report.seed_summary([row(0, 0.2), row(1, 0.4), row(1, 0.9)]) == []  # seed 1 twice: which one counts?


def test_a_new_preset_adopts_the_runs_that_trained_its_settings_on_its_task(tmp_path):
    """``preset_variants.py --on`` rows (another preset's settings on a task, ``settings_from``) become a new preset's
    runs when that preset ships the same task, env arguments and settings; not when the env arguments differ."""
    p = next(p for p in PRESETS if p.name == "qmix-Foraging-10x10-3p-3f-masked-last-action")
    src = next(q for q in PRESETS if q.name != p.name and q.settings == p.settings)
    frames = p.settings["total_frames"] + 800  # the collector's last whole batch past the budget
    path = tmp_path / "store.jsonl"
    for seed, kwargs, source in ((0, p.env_kwargs, src.name), (1, p.env_kwargs, src.name),
                                 (2, {"mask_invalid_actions": True}, src.name), (3, p.env_kwargs, "defaults")):
        results_io.add_run("preset_variants", {"algorithm": "qmix", "env": p.env, "env_kwargs": kwargs,
                                               "settings_from": source, "label": "on", "kw": {}, "seed": seed,
                                               "score": 0.5, "frames": frames}, out=tmp_path)
    assert sorted(r["seed"] for r in results_store.adopt_in_store(p.name, "on", path)) == [0, 1]
    rows = {r["seed"]: r for r in results_store.current(results_store.read(path))}
    assert rows[0]["preset"] == rows[1]["preset"] == p.name and "settings_from" not in rows[0]["extra"]
    assert rows[2]["preset"] is None and rows[2]["extra"]["settings_from"] == src.name  # other env arguments
    assert rows[3]["preset"] is None  # settings that no shipped preset has


def test_the_headline_tables_note_gives_the_planners_solved_range_from_its_rows():
    planner = [r for r in results_store.current(ROWS, "lbf_planner") if r["extra"].get("policy") == "planner"]
    assert planner  # benchmarks/lbf_planner.py's rows are in the store
    low = min(r["extra"]["solved"] for r in planner)
    assert f"reaches on {low:.2%}-" in report.readme_table(ROWS)
    without = [r for r in ROWS if r["benchmark"] != "lbf_planner"]
    assert "scripted planner" not in report.readme_table(without)
