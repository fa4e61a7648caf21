"""The episode file (format, ignored masks, old files) and the explanation viewer, the latter in a real
headless Chromium driven by Playwright: the page loads from disk with no errors and no network, the
slider, the source toggle, the timeline and hovering draw what the episode file holds, and a
screenshot of the world has the agents' colours where the agents are.

The browser tests skip where ``playwright`` or a ``chromium`` executable is missing (``.ci/run``
installs both); nothing is downloaded (no ``playwright install``)."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_actor_attn import make_critic, make_policy, make_simple_spread_env
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.envs import make_env
from torchrl_actor_attn.envs.scenarios import attention_ground_truth
from torchrl_actor_attn.explain import (
    EPISODE_FORMAT,
    ExplanationEpisode,
    explain_episode,
    load_episode,
)
from torchrl_actor_attn.explain.viewer import CHROMIUM_ARGS, episode_page, page_data, write_viewer

ROOT = Path(__file__).resolve().parents[1]
OLD_FILE = ROOT / "results" / "explain" / "episode" / "seed0.json"  # written before the format was versioned
EXAMPLE = ROOT / "results" / "explain" / "viewer" / "seed3.html"


def _tiny(n_agents=3):
    ep = ExplanationEpisode(agent_pos=np.zeros((3, n_agents, 2)), landmark_pos=np.ones((2, 2)),
                            actor_attention=np.full((2, n_agents, n_agents), 1 / (n_agents - 1)) * (1 - np.eye(n_agents)))
    return ep


# ------------------------------------------------------------------------------ the episode file
def test_ignored_masks_are_exact_zeros_of_the_unrounded_attention():
    ep = _tiny()
    ep.actor_attention[1, 0] = [0, 1 - 1e-7, 1e-7]  # rounds to 0 in the JSON, but is not ignored
    ep.actor_attention[1, 1] = [1, 0, 0]
    d = ep.to_dict()
    assert d["actor_attention"][1][0][2] == 0.0
    assert d["ignored"][1][0] == [False, False, False]
    assert d["ignored"][1][1] == [False, False, True]  # own column never a key, agent_2 exactly 0
    assert "critic_ignored" not in d and "landmark_ignored" not in d


def test_episode_round_trips_through_its_dict_with_partners_and_landmark_attention():
    ep = _tiny(4)
    ep.partners = (1, 0, None, None)
    ep.__post_init__()
    ep.landmark_attention = np.zeros((2, 4, 2))
    ep.__post_init__()
    back = ExplanationEpisode.from_dict(json.loads(json.dumps(ep.to_dict())))
    assert back.partners == (1, 0, None, None) and back.landmark_attention.shape == (2, 4, 2)
    np.testing.assert_allclose(back.actor_attention, ep.actor_attention, atol=1e-5)
    assert np.asarray(ep.to_dict()["landmark_ignored"]).all()
    with pytest.raises(ValueError, match="partners must give each of the 4 agents"):
        ExplanationEpisode(agent_pos=ep.agent_pos, landmark_pos=ep.landmark_pos,
                           actor_attention=ep.actor_attention, partners=(1, 0, 7, None))


def test_an_old_file_loads_and_gets_the_current_format():
    episode, document = load_episode(OLD_FILE)
    assert "format" not in json.loads(OLD_FILE.read_text())
    assert document["format"] == EPISODE_FORMAT and episode.n_steps == 25
    assert np.asarray(document["episode"]["ignored"]).shape == (25, 3, 3)
    assert np.asarray(document["episode"]["critic_ignored"]).shape == (25, 3, 4, 3)
    assert document["command"].startswith("actor-attn explain")


@pytest.mark.parametrize("text, message", [
    ("{not json", "not a JSON file"),
    ("[1, 2]", "not an episode file"),
    ('{"episode": {"agent_pos": [[[0, 0], [1, 1]]]}}', "the episode has no 'landmark_pos'"),
    ('{"format": "torchrl_actor_attn.episode.7", "episode": {}}', "is newer than this package reads"),
    ('{"format": "something.else", "episode": {}}', "unknown episode format 'something.else'"),
    ('{"episode": {"agent_pos": "abc", "landmark_pos": [[0, 0]], "actor_attention": [[[0]]]}}', "malformed episode"),
])
def test_unusable_files_name_the_problem(tmp_path, text, message):
    path = tmp_path / "ep.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        load_episode(path)
    assert str(path) in str(err.value)
    with pytest.raises(FileNotFoundError):
        load_episode(tmp_path / "missing.json")


def test_explain_episode_records_the_true_partners_of_rover_tower():
    env = make_env("rover_tower", max_cycles=3)
    ep = explain_episode(make_policy(env, hidden=8), env, seed=4, steps=(1,),
                         partners=attention_ground_truth("rover_tower"))
    names = list(ep.agent_names)
    assert len(ep.partners) == len(names) == 8
    for i, p in enumerate(ep.partners):  # rovers pair with towers and back
        assert p is not None and names[i].split("_")[0] != names[p].split("_")[0] and ep.partners[p] == i


def test_page_data_regroups_every_source_and_marks_mismatches():
    ep = _tiny()
    ep.critic_attention = np.stack([ep.actor_attention, ep.actor_attention[:, :, ::-1] * 0], axis=2)
    ep.__post_init__()
    raw = ep.to_dict()
    raw["importance"] = [[[0, 0.1, 0.9], [0.5, 0, 0.4], [0.2, 0.8, 0]]] * 2
    data = page_data({"episode": raw, "command": "x"})
    assert [s["id"] for s in data["sources"]] == ["actor", "critic", "critic-0", "critic-1", "importance"]
    assert data["sources"][3]["ignored"][0][0] == [False, True, True]
    # uniform actor rows tie every key: a tie with the most important one is no mismatch
    assert data["mismatch"] == [[False, False, False]] * 2
    raw["importance"] = [[[0, 0.1]]]
    with pytest.raises(ValueError, match="'importance' must be \\[2, 3, 3\\]"):
        page_data({"episode": raw})


def test_the_page_is_self_contained(tmp_path):
    page = episode_page(load_episode(OLD_FILE)[1])
    assert "://" not in page and "<link" not in page and " src=" not in page
    assert "default-src 'none'" in page  # the browser itself refuses any fetch


def test_cli_view_writes_the_page_and_refuses_bad_files(tmp_path, capsys):
    out = tmp_path / "page.html"
    assert main(["view", str(OLD_FILE), "--out", str(out)]) == 0
    assert out.read_text().startswith("<!DOCTYPE html>") and f"html: {out}" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["view", str(bad)]) == 2
    assert "not a JSON file" in capsys.readouterr().err and not (tmp_path / "bad.html").exists()
    assert main(["view", str(tmp_path / "none.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["view", str(OLD_FILE), "--out", str(OLD_FILE)]) == 2
    assert "the episode file itself" in capsys.readouterr().err


def test_cli_explain_html_writes_the_page_from_its_json(tmp_path):
    from torchrl_actor_attn.checkpoint import save_checkpoint
    from torchrl_actor_attn.training import TrainConfig, build_components

    cfg = TrainConfig(hidden=16, n_heads=2, max_cycles=5, batch_size=8, num_envs=1, episodes=1)
    _, policy, _, loss, _ = build_components(cfg)
    path = tmp_path / "best.pt"
    save_checkpoint(path, {"config": cfg.to_dict(), "policy": policy.state_dict(), "loss": loss.state_dict()})
    assert main(["explain", str(path), "--seed", "2", "--steps", "1-2", "--no-gif", "--html",
                 "--out", str(tmp_path / "ex")]) == 0
    record = json.loads((tmp_path / "ex" / "seed2.json").read_text())
    assert record["format"] == EPISODE_FORMAT and record["files"]["html"].endswith("seed2.html")
    page = (tmp_path / "ex" / "seed2.html").read_text()
    assert page == episode_page(load_episode(tmp_path / "ex" / "seed2.json")[1],
                                title="ac-head, seed 2: actor-attention")


# ------------------------------------------------------------------------------ in a browser
def _episodes(root: Path) -> dict[str, Path]:
    """Episode files and their pages: simple_spread ac-head with a critic (one key set to exactly
    zero, an importance beside the attention), ac-local with sparsemax (entity slots, landmarks
    included, exact zeros from the model),
    Rover-Tower (two groups, true partners) and collect_treasure's ac-local (two groups, moving
    landmarks)."""
    torch.manual_seed(0)
    pages = {}
    env = make_simple_spread_env(max_cycles=8)
    ep = explain_episode(make_policy(env, hidden=8), env, seed=1, critic=make_critic(env, hidden=8, n_heads=2))
    ep.actor_attention[2, 0] = [0.0, 1.0, 0.0]  # sparse attention: agent_2 ignored by agent_0 at step 3
    raw = ep.to_dict()
    importance = np.array(ep.actor_attention)  # agrees with the attention ...
    importance[4, 0] = [0.0, -0.2, 0.7] if ep.actor_attention[4, 0, 1] > ep.actor_attention[4, 0, 2] else [0.0, 0.7, -0.2]
    raw["importance"] = np.round(importance, 5).tolist()  # ... except at step 5 for agent_0
    pages["spread"] = raw
    env = make_simple_spread_env(max_cycles=6)
    local = make_policy(env, "ac-local", hidden=8, actor_attention="sparsemax")
    with torch.no_grad():  # sharper scores than a fresh net's: sparsemax gives exact zeros
        for p in local.parameters():
            p.mul_(4)
    pages["local"] = explain_episode(local, env, seed=2).to_dict()
    env = make_env("rover_tower", max_cycles=6)
    pages["rover"] = explain_episode(make_policy(env, hidden=8), env, seed=3, critic=make_critic(env, hidden=8, n_heads=2),
                                     partners=attention_ground_truth("rover_tower")).to_dict()
    env = make_env("collect_treasure", max_cycles=6)  # two groups, ac-local's slots, treasures that move
    pages["treasure"] = explain_episode(make_policy(env, "ac-local", hidden=8), env, seed=0).to_dict()
    out = {}
    scene = {"seed": 1, "target": 0, "taker": 1, "initial_landmark": 0, "final_landmark": 2, "score": 0.1}
    for name, episode in pages.items():
        path = root / f"{name}.json"
        meta = {"scene": scene} if name == "spread" else {}  # as actor-attn scenes writes it
        path.write_text(json.dumps({"format": EPISODE_FORMAT, "command": f"test {name}", **meta, "episode": episode}))
        out[name] = write_viewer(path)
    return out


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium executable (apt-get install chromium)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
        yield b
        b.close()


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    return _episodes(tmp_path_factory.mktemp("viewer"))


class Page:
    """A loaded viewer page, with every console error, page error and non-file request it caused."""

    def __init__(self, browser, path: Path):
        self.page = browser.new_page(viewport={"width": 1100, "height": 1000}, device_scale_factor=1)
        self.errors, self.requests = [], []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type in ("error", "warning") else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(path.as_uri())
        self.page.wait_for_selector("body[data-ready=true]")
        self.data = json.loads(path.with_suffix(".json").read_text())["episode"] if path.with_suffix(".json").exists() else None

    def drawn(self):
        return self.page.evaluate("viewer.drawn()")

    def step(self, k: int):
        self.page.fill("#step", str(k))
        assert self.page.get_attribute("#world", "data-step") == str(k)

    def close(self):
        self.page.close()


@pytest.fixture
def open_page(browser):
    opened = []

    def _open(path):
        opened.append(Page(browser, path))
        return opened[-1]

    yield _open
    for p in opened:
        p.close()


def _values(drawn, agent):
    return {d["index"]: d["value"] for d in drawn if d["agent"] == agent and d["kind"] == "agent"}


@pytest.mark.parametrize("name", ["spread", "local", "rover", "treasure"])
def test_page_loads_from_disk_without_errors_or_network(open_page, pages, name):
    page = open_page(pages[name])
    assert page.page.title() and page.page.get_attribute("#world", "data-step") == "1"
    n = page.page.evaluate("viewer.data.agents.length")
    page.page.evaluate(f"viewer.setAgents({list(range(n))})")  # every agent's arrows, at every step
    for k in range(1, page.page.evaluate("viewer.data.n_steps") + 1):
        page.step(k)
    assert page.errors == []
    assert all(url.startswith(("file:", "data:")) for url in page.requests), page.requests


def test_committed_example_loads_without_errors(open_page):
    page = open_page(EXAMPLE)
    assert page.errors == [] and all(u.startswith(("file:", "data:")) for u in page.requests)
    assert page.page.evaluate("viewer.data.n_steps") == 25


def test_episode_facts_list_returns_collisions_and_the_cooperative_scene(open_page, pages):
    page = open_page(pages["spread"])
    facts = page.page.inner_text("#facts")
    returns = np.asarray(page.data["rewards"]).sum(axis=0)
    assert f"agent_0 (red) {returns[0]:.3f}" in facts and "collisions" in facts
    assert "agent_0 (red) ends at landmark_2, not landmark_0" in facts and "agent_1 (green) takes" in facts
    assert "most-attended key is not the most important one in 1 of 24" in facts
    assert page.page.evaluate("viewer.state.agents") == [0]  # the scene's target is chosen first


def test_slider_and_keys_draw_that_steps_attention(open_page, pages):
    page = open_page(pages["spread"])
    att = np.asarray(page.data["actor_attention"])
    for k in (1, 4, 8):
        page.step(k)
        assert _values(page.drawn(), 0) == pytest.approx({j: att[k - 1, 0, j] for j in (1, 2)}, abs=1e-9)
        widths = {d["index"]: d["width"] for d in page.drawn()}
        assert widths[1] * att[k - 1, 0, 2] == pytest.approx(widths[2] * att[k - 1, 0, 1], rel=1e-6)  # width ∝ weight
    page.page.click("#title")  # focus off the slider: the page's own keys
    page.page.keyboard.press("ArrowLeft")
    assert page.page.get_attribute("#world", "data-step") == "7"
    page.page.keyboard.press("Home")
    page.page.keyboard.press("ArrowRight")
    assert page.page.evaluate("viewer.state.step") == 2
    rows = page.page.eval_on_selector_all("#keys-table tr[data-kind]", "rs => rs.map(r => [r.dataset.index, +r.dataset.value])")
    assert rows == [["1", att[1, 0, 1]], ["2", att[1, 0, 2]]]


def _wait(page, condition: str, timeout: float = 5.0) -> None:
    """Poll ``condition`` in the page (``wait_for_function`` evaluates a string, which the page's CSP forbids)."""
    import time

    end = time.monotonic() + timeout
    while not page.page.evaluate(condition):
        assert time.monotonic() < end, f"timed out waiting for {condition}"
        page.page.wait_for_timeout(50)


def test_play_pause_and_speed(open_page, pages):
    page = open_page(pages["spread"])
    page.page.select_option("#speed", "4")  # 8 steps a second
    page.page.click("#play")
    assert page.page.inner_text("#play") == "Pause"
    _wait(page, "viewer.state.step >= 3")
    page.page.click("#play")
    stopped = page.page.evaluate("viewer.state.step")
    page.page.wait_for_timeout(300)
    assert page.page.evaluate("[viewer.state.playing, viewer.state.step]") == [False, stopped]
    page.page.click("#title")
    page.page.keyboard.press(" ")  # space plays from the page too, and stops at the last step
    _wait(page, "!viewer.state.playing")
    assert page.page.evaluate("viewer.state.step") == 8 and page.page.inner_text("#play") == "Play"


def test_zero_weight_keys_show_as_ignored(open_page, pages):
    page = open_page(pages["spread"])
    page.step(3)
    ignored = {d["index"]: d["ignored"] for d in page.drawn()}
    assert ignored == {1: False, 2: True}
    assert page.page.get_attribute("#keys-table tr[data-index='2']", "data-ignored") == "true"
    assert "ignored" in page.page.inner_text("#keys-table tr[data-index='2']")


def test_sparse_attention_zeros_are_drawn_as_the_files_ignored_masks(open_page, pages):
    page = open_page(pages["local"])
    d = page.data
    ignored = {"agent": np.asarray(d["ignored"]), "landmark": np.asarray(d["landmark_ignored"])}
    values = {"agent": np.asarray(d["actor_attention"]), "landmark": np.asarray(d["landmark_attention"])}
    assert ignored["agent"].sum() + ignored["landmark"].sum() > 0  # sparsemax zeroed some keys
    page.page.evaluate("viewer.setAgents([0, 1, 2])")
    seen = 0
    for k in range(1, d["n_steps"] + 1):
        page.step(k)
        for a in page.drawn():
            assert a["ignored"] == bool(ignored[a["kind"]][k - 1, a["agent"], a["index"]])
            assert a["ignored"] == (values[a["kind"]][k - 1, a["agent"], a["index"]] == 0)
            seen += a["ignored"]
    assert seen == ignored["agent"].sum() + ignored["landmark"].sum()


def test_source_toggle_switches_between_actor_critic_heads_and_importance(open_page, pages):
    page = open_page(pages["spread"])
    d = page.data
    critic = np.asarray(d["critic_attention"])
    page.step(6)
    page.page.check("#source-critic")
    assert page.page.get_attribute("#world", "data-source") == "critic"
    mean = np.round(critic[5, 0].mean(axis=0), 5)
    assert _values(page.drawn(), 0) == pytest.approx({1: mean[1], 2: mean[2]}, abs=1e-9)
    page.page.select_option("#head", "critic-1")
    assert _values(page.drawn(), 0) == pytest.approx({1: critic[5, 0, 1, 1], 2: critic[5, 0, 1, 2]}, abs=1e-9)
    page.page.check("#source-importance")
    imp = np.asarray(d["importance"])
    assert _values(page.drawn(), 0) == pytest.approx({1: imp[5, 0, 1], 2: imp[5, 0, 2]}, abs=1e-9)
    page.page.check("#source-actor")
    assert page.page.get_attribute("#world", "data-source") == "actor"
    page.step(5)  # the step where the most-attended key is not the most important one
    assert page.page.is_visible("#mismatch-note")
    page.step(4)
    assert not page.page.is_visible("#mismatch-note")
    assert page.page.evaluate("viewer.data.mismatch.map(r => r[0])") == [s == 4 for s in range(8)]


def test_hover_names_the_key_and_its_value_and_the_timeline_jumps(open_page, pages):
    page = open_page(pages["spread"])
    page.step(2)
    arrow = next(d for d in page.drawn() if d["index"] == 1)
    box = page.page.locator("#world").bounding_box()
    page.page.mouse.move(box["x"] + (arrow["x0"] + arrow["x1"]) / 2, box["y"] + (arrow["y0"] + arrow["y1"]) / 2)
    tip = page.page.inner_text("#tooltip")
    assert tip.startswith("agent_0 (red) → agent_1 (green): ") and f"{arrow['value']:.3f}" in tip
    tl = page.page.locator("#timeline").bounding_box()
    x = page.page.evaluate("viewer.timelineX(6)")
    page.page.mouse.click(tl["x"] + x, tl["y"] + 60)
    assert page.page.get_attribute("#world", "data-step") == "6"
    assert page.page.get_attribute("#timeline", "data-step") == "6"


def _rgb(hex_color: str) -> np.ndarray:
    return np.array([int(hex_color[k:k + 2], 16) for k in (1, 3, 5)])


def _shot(page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.page.locator("#world").screenshot())).convert("RGB")).astype(int)


def _check_colours(page, step: int) -> int:
    """Screenshot the world canvas at ``step``: with no arrows drawn, each agent's centre has its
    colour (agents whose centre another entity covers are skipped); with agent 0's arrows drawn,
    a quarter of the way along each wide arrow has the arrow colour. Returns the agents checked."""
    page.step(step)
    chosen = page.page.evaluate("viewer.state.agents.slice()")
    page.page.evaluate("viewer.setAgents([])")
    shot = _shot(page)
    data = page.page.evaluate("viewer.data")
    pos, lm = data["agent_pos"][step - 1], data["landmark_pos"][step - 1]
    checked = 0
    for i, agent in enumerate(data["agents"]):
        covered = any(np.hypot(*np.subtract(pos[i], pos[j])) < data["agents"][j]["size"] + 0.02 for j in range(len(pos)) if j > i)
        covered |= any(np.hypot(*np.subtract(pos[i], q)) < data["landmarks"][k]["size"] + 0.03 for k, q in enumerate(lm))
        x, y = page.page.evaluate(f"viewer.toCanvas({pos[i][0]}, {pos[i][1]})")
        if covered or not (2 <= x < shot.shape[1] - 2 and 2 <= y < shot.shape[0] - 2):
            continue
        patch = shot[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2].reshape(-1, 3)
        assert np.abs(patch - _rgb(agent["color"])).max() <= 2, (i, agent, patch)
        checked += 1
    page.page.evaluate("viewer.setAgents([0])")
    shot = _shot(page)
    for d in page.drawn():
        if d["width_px"] >= 6 and not d["ignored"]:
            x, y = d["x0"] + 0.25 * (d["x1"] - d["x0"]), d["y0"] + 0.25 * (d["y1"] - d["y0"])
            color = data["colors"]["arrow" if d["kind"] == "agent" else "landmark_arrow"]
            assert np.abs(shot[int(round(y)), int(round(x))] - _rgb(color)).max() <= 2, d
    page.page.evaluate(f"viewer.setAgents({json.dumps(chosen)})")
    return checked


def test_screenshot_has_the_agents_colours_where_the_agents_are(open_page, pages):
    page = open_page(pages["spread"])
    assert _check_colours(page, 1) + _check_colours(page, 8) >= 4
    first = page.page.locator("#world").screenshot()
    page.step(2)
    assert page.page.locator("#world").screenshot() != first  # a step change redraws the world


def test_ac_local_draws_its_landmark_slots(open_page, pages):
    page = open_page(pages["local"])
    page.step(3)
    latt = np.asarray(page.data["landmark_attention"])
    drawn = {d["index"]: d["value"] for d in page.drawn() if d["kind"] == "landmark"}
    assert drawn == pytest.approx({k: latt[2, 0, k] for k in range(3)}, abs=1e-9)
    row = sum(d["value"] for d in page.drawn())
    assert row == pytest.approx(1.0, abs=1e-4)  # agents and landmarks together sum to one
    assert _check_colours(page, 1) >= 1


def test_multi_group_episode_colours_groups_and_rings_the_true_partner(open_page, pages):
    page = open_page(pages["rover"])
    data = page.page.evaluate("viewer.data")
    names = [a["name"] for a in data["agents"]]
    assert {a["color"] for a in data["agents"]} == {"#d62728", "#2ca02c"}  # one colour per group
    page.page.check("#agent-3")  # rover_3 beside rover_0
    assert page.page.get_attribute("#world", "data-agents") == "0,3"
    att = np.asarray(page.data["actor_attention"])
    page.step(4)
    for i in (0, 3):
        assert _values(page.drawn(), i) == pytest.approx({j: att[3, i, j] for j in range(8) if j != i}, abs=1e-9)
    partner = data["partners"][0]
    assert names[0].startswith("rover") and names[partner].startswith("tower")
    assert "true partner" in page.page.inner_text(f"#keys-table tr[data-index='{partner}']")
    page.page.check("#source-critic")
    critic = np.asarray(page.data["critic_attention"])
    assert _values(page.drawn(), 3) == pytest.approx(
        {j: np.round(critic[3, 3, :, j].mean(), 5) for j in range(8) if j != 3}, abs=1e-9)
    assert _check_colours(page, 1) >= 2
    assert page.errors == []


def test_screenshot_script_writes_the_docs_picture(browser, tmp_path, monkeypatch):
    import importlib.util

    from PIL import Image

    spec = importlib.util.spec_from_file_location("viewer_screenshot", ROOT / "scripts" / "viewer_screenshot.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "shot.png"
    assert script.screenshot(EXAMPLE, out, step=2, agents=[0, 2], browser=browser) == []
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] == 1100
    broken = tmp_path / "broken.html"
    broken.write_text(EXAMPLE.read_text() +
                      "<script>console.error('boom')</script>")
    problems = script.screenshot(broken, tmp_path / "b.png", browser=browser)
    assert any("boom" in p for p in problems)


@pytest.mark.parametrize("page, title", [(EXAMPLE, "ac-head, seed 3: actor-attention"),
                                         (EXAMPLE.parent / "rover" / "seed0.html", "ac-head, seed 0: actor-attention")])
def test_committed_example_pages_are_current(page, title):
    """The committed pages are what today's viewer makes of their JSON (after a change to the viewer:
    ``actor-attn view results/explain/viewer/seed3.json --title "..."``, see results/explain/README.md)."""
    assert page.read_text() == episode_page(load_episode(page.with_suffix(".json"))[1], title=title), \
        f"{page} is stale: rerun actor-attn view {page.with_suffix('.json').relative_to(ROOT)} --title {title!r}"
