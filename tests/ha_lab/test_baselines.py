"""The paper's baselines (App. C): CEM, MGS search, BC/IQL relabelling and training, MPC,
agents."""
import warnings

import numpy as np
import pytest
import torch

from ha_lab.baselines.cem import CEMConfig, CEMError, optimize
from ha_lab.baselines.monolithic import MonolithicGraph, build_monolithic_graph, set_keys
from ha_lab.baselines.relabel import goal_stack, relabelled_transitions, to_replay_buffer

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LOW = np.array([-0.2, -0.2, 0.0, -0.4, -0.4, -0.08], np.float32)
HIGH = np.array([0.2, 0.2, 0.08, 0.4, 0.4, 0.08], np.float32)


# ---- CEM ---------------------------------------------------------------------------------------
def test_cem_finds_the_optimum_of_a_quadratic():
    target = torch.tensor([[0.3, -0.7, 0.1], [0.0, 0.5, -0.2]])
    result = optimize(lambda x: ((x - target) ** 2).sum(dim=(-1, -2)), -torch.ones(2, 3),
                      torch.ones(2, 3), CEMConfig(), generator=torch.Generator().manual_seed(0))
    assert result.x.shape == (2, 3)
    assert torch.allclose(result.x, target, atol=1e-2)
    assert result.cost < 1e-3
    assert all(a >= b for a, b in zip(result.history, result.history[1:]))  # best cost never rises


def test_cem_respects_the_box_and_x0():
    # the unconstrained optimum (2.0) lies outside the box: CEM must stop at the bound
    result = optimize(lambda x: ((x - 2.0) ** 2).sum(-1), torch.zeros(2), torch.ones(2),
                      CEMConfig(iterations=8, population=100), x0=torch.full((2,), 0.5),
                      generator=torch.Generator().manual_seed(1))
    assert torch.all(result.x <= 1.0) and torch.all(result.x >= 0.0)
    assert torch.allclose(result.x, torch.ones(2), atol=2e-2)


def test_cem_nan_costs_never_win_and_all_nan_raises():
    target = torch.tensor([0.3, -0.5])

    def cost(x):  # NaN on the half-plane x0 > 0, which holds the true optimum
        return torch.where(x[:, 0] > 0, torch.full((len(x),), float("nan")),
                           ((x - target) ** 2).sum(-1))

    result = optimize(cost, -torch.ones(2), torch.ones(2),
                      generator=torch.Generator().manual_seed(0))
    assert np.isfinite(result.cost) and result.x[0] <= 0
    with pytest.raises(CEMError):
        optimize(lambda x: torch.full((len(x),), float("nan")), -torch.ones(2), torch.ones(2))
    with pytest.raises(CEMError):  # shape contract: one cost per candidate
        optimize(lambda x: x.sum(), -torch.ones(2), torch.ones(2))
    with pytest.raises(ValueError):
        optimize(lambda x: x.sum(-1), torch.ones(2), torch.ones(2))


# ---- MGS ---------------------------------------------------------------------------------------
def _line_graph():
    """Nodes A=(0,1) -> B=(0,2) -> C=(1,2) and a shortcut A -> C; D=(3,3) is unreachable."""
    keys = np.array([[0, 1], [0, 2], [1, 2], [3, 3]])
    src, dst = np.array([0, 1, 0]), np.array([1, 2, 2])
    actions = np.eye(6, dtype=np.float32)[:3]
    return MonolithicGraph(keys, src, dst, actions)


def test_mgs_dijkstra_takes_the_first_edge_of_the_shortest_path():
    g = _line_graph()
    r = g.plan(np.array([1, 0]), np.array([2, 1]))  # slot order must not matter once sorted
    assert r.status == "planned" and r.path_length == 1  # the shortcut A -> C
    np.testing.assert_array_equal(r.action, np.eye(6)[2])
    r = g.plan(set_keys(np.array([0, 1])), set_keys(np.array([2, 0])))  # A -> B
    assert r.status == "planned" and r.path_length == 1
    np.testing.assert_array_equal(r.action, np.eye(6)[0])


def test_mgs_fallbacks():
    g = _line_graph()
    assert g.plan(np.array([5, 6]), np.array([1, 2])).status == "unbound_current"
    # another set size
    assert g.plan(np.array([0, 1]), np.array([0, 1, 2])).status == "unbound_goal"
    assert g.plan(np.array([0, 1]), np.array([1, 0])).status == "at_goal"
    r = g.plan(np.array([0, 1]), np.array([3, 3]))
    assert r.status == "no_path" and r.action is None


def test_mgs_build_dedupes_edges_keeps_the_last_action_and_roundtrips(tmp_path):
    # two videos, three frames, two slots; both videos take node (0,1) -> (0,2) with other actions
    ids = np.array([[[0, 1], [0, 2], [0, 2]], [[1, 0], [2, 0], [2, 1]]])
    actions = np.arange(2 * 2 * 6, dtype=np.float32).reshape(2, 2, 6)
    g = build_monolithic_graph(ids, actions)
    assert g.num_nodes == 3 and g.num_edges == 2  # (0,1)->(0,2) once, (0,2)->(1,2); no self-loop
    r = g.plan(np.array([0, 1]), np.array([0, 2]))
    np.testing.assert_array_equal(r.action, actions[1, 0])  # the later video overwrote the first
    assert g.matrix.data.max() == 1.0  # unit weights, not summed duplicates
    r2 = g.plan(np.array([0, 1]), np.array([1, 2]))
    assert r2.path_length == 2
    g2 = MonolithicGraph.load(g.save(tmp_path / "mgs"))
    np.testing.assert_array_equal(g2.plan(np.array([0, 1]), np.array([1, 2])).action, r2.action)
    # absent slots are left out of the key: a set with an extra empty slot binds to the same node
    keys = set_keys(np.array([0, 1, 7]), present=np.array([True, True, False]))
    assert g.node(keys) == g.node(np.array([1, 0]))


# ---- BC / IQL dataset conversion ---------------------------------------------------------------
def _videos(e=6, t=5, size=64, seed=0):
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(e, t, size, size, 3), dtype=np.uint8)
    actions = rng.uniform(LOW, HIGH, size=(e, t - 1, 6)).astype(np.float32)
    return images, actions


def test_relabelled_goals_are_later_frames_of_the_same_video():
    images, actions = _videos()
    tr = relabelled_transitions(images, actions, seed=0)
    assert tr["observations"].shape == (6 * 4, 6, 64, 64) and tr["observations"].dtype == np.uint8
    assert np.all(tr["goal_index"] > tr["frame_index"])
    reached = tr["goal_index"] == tr["frame_index"] + 1
    np.testing.assert_array_equal(tr["rewards"], reached.astype(float))
    np.testing.assert_array_equal(tr["terminals"], tr["rewards"])
    v, i, j = 2, tr["frame_index"][9], tr["goal_index"][9]  # transition 9 = video 2, frame 1
    np.testing.assert_array_equal(tr["observations"][9], goal_stack(images[v, i], images[v, j]))
    np.testing.assert_array_equal(tr["next_observations"][9, :3],
                                  images[v, i + 1].transpose(2, 0, 1))
    assert 0 < reached.mean() < 1  # both reached and not-yet-reached goals occur


def test_replay_buffer_samples_goal_stacked_transitions():
    images, actions = _videos()
    buffer = to_replay_buffer(images, actions, seed=0)
    assert buffer.transition_count == 6 * 4  # T - 1 transitions per video (each ends in a timeout)
    np.random.seed(0)
    batch = buffer.sample_transition_batch(32)
    obs = batch.observations
    assert obs.shape == (32, 6, 64, 64)  # d3rlpy batches as float32; the values stay raw pixels
    assert obs.min() >= 0 and obs.max() <= 255 and np.all(obs == np.round(obs))
    assert set(np.unique(batch.rewards)) <= {0.0, 1.0}
    np.testing.assert_array_equal(batch.rewards[:, 0], batch.terminals[:, 0])
    # the goal half of next_observation is the goal half of observation (the goal is fixed)
    np.testing.assert_array_equal(batch.next_observations[:, 3:], obs[:, 3:])


@pytest.mark.parametrize("method", ["bc", "iql"])
def test_offline_rl_trains_scales_actions_and_roundtrips(method, tmp_path):
    from ha_lab.baselines.offline_rl import OfflineRLConfig, load_agent, train

    images, actions = _videos(e=4)
    cfg = OfflineRLConfig(method=method, batch_size=8, feature_size=32)
    algo = train(cfg, images, actions, LOW, HIGH, steps=10, out=tmp_path, log_every=5,
                 progress=False)
    scaled = algo.action_scaler.transform_numpy(np.stack([LOW, HIGH, (LOW + HIGH) / 2]))
    np.testing.assert_allclose(scaled, [[-1] * 6, [1] * 6, [0] * 6], atol=1e-6)
    assert (tmp_path / "policy.pt").stat().st_size < 1_000_000 and (tmp_path / "log.csv").exists()
    agent = load_agent(tmp_path)
    obs = {"image": images[0, 0], "goal": images[0, 3]}
    a = agent.act(obs)
    assert a.shape == (6,) and a.dtype == np.float32 and np.all(a >= LOW) and np.all(a <= HIGH)
    expected = algo.predict(goal_stack(obs["image"], obs["goal"])[None])[0]
    np.testing.assert_allclose(a, np.clip(expected, LOW, HIGH), atol=1e-6)


# ---- MPC ---------------------------------------------------------------------------------------
def _grid_dynamics(env):
    """A perfect block-rearrange model on oracle states: the block within pick_threshold of w
    snaps to the cell nearest w + Δw (batched over candidates, like dSLATE's predict_state)."""
    low = torch.tensor(env.workspace_low[:2], dtype=torch.float32)
    span = torch.tensor(env.workspace_high[:2] - env.workspace_low[:2], dtype=torch.float32)
    cells = torch.tensor(env.cells[:, :2], dtype=torch.float32)

    def predict_state(s, a):
        pos = (s + 1) / 2 * span + low  # oracle s = (x, y) normalised to [-1, 1]
        d = torch.linalg.norm(pos[..., :2] - a[:, None, :2], dim=-1)
        # empty slots: never picked
        d = torch.where(s.abs().sum(-1) > 0, d, torch.full_like(d, 1e9))
        k = d.argmin(-1)
        hit = d.gather(1, k[:, None])[:, 0] <= env.pick_threshold
        cell = torch.linalg.norm(cells[None] - (a[:, None, :2]
                                                + a[:, None, 3:5]), dim=-1).argmin(-1)
        out = s.clone()
        rows = torch.arange(len(s))[hit]
        out[rows, k[hit]] = (cells[cell[hit]] - low) / span * 2 - 1
        return out

    return predict_state


def test_mpc_with_a_perfect_model_solves_block_rearrange():
    from ha_lab.baselines.mpc import ActionBox, MPCAgent, MPCConfig, MPCPlanner
    from ha_lab.eval.entity_sources import OracleSource
    from ha_sim_bridge.envs import make_env

    env = make_env("block-rearrange", num_objects=3)
    try:
        data_actions = np.array([[-0.15, -0.15, 0.04, 0.3, 0.3, 0.0],
                                 [0.15, 0.15, 0.04, -0.3, -0.3, 0.0]])
        box = ActionBox.for_data(env.workspace_low, env.workspace_high, data_actions)
        # the fixed height stays fixed
        assert list(box.free) == [True, True, False, True, True, False]
        agent = MPCAgent(MPCPlanner(_grid_dynamics(env), box, MPCConfig()), OracleSource(), seed=0)
        obs, info = env.reset(seed=3)
        agent.reset(obs, info)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
            done = terminated or truncated
        assert info["fractional_success"] == 1.0 and info["steps"] <= info["horizon"]
        assert len(agent.plan_seconds) == info["steps"]
    finally:
        env.close()


# ---- every method through the harness -----------------------------------------------------------
@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """A tiny 3-object dataset, HA's oracle graph and MGS graph on it, BC/IQL checkpoints trained
    for 10 steps through the CLI, and a randomly initialised tiny dSLATE checkpoint."""
    import dataclasses
    import json

    from ha_lab.cli import main
    from ha_lab.eval.entity_sources import dataset_chunks
    from ha_perception.checkpoint import FORMAT
    from ha_perception.config import config_to_dict, named_config
    from ha_perception.model import build_model
    from ha_planner.build import build_graph, build_graph_from_arrays
    from ha_planner.graph_files import save_graph
    from ha_planner.graph_meta import GraphConfig
    from ha_sim_bridge.dataset import generate
    from ha_sim_bridge.oracle import dataset_entities

    root = tmp_path_factory.mktemp("baselines")
    ds = generate("block-rearrange", root / "data", episodes=30, num_objects=3, progress=False)
    arrays = ds.load()
    ent = dataset_entities(arrays, ds.meta["workspace_low"], ds.meta["workspace_high"], state="xy")
    ha = build_graph_from_arrays(ent, arrays["actions"],
                                 GraphConfig.for_env("block-rearrange", num_clusters=16))
    save_graph(ha, root / "graph")
    common = ["--env", "block-rearrange", "--data", str(root / "data")]
    assert main(["baseline", "build-mgs", *common, "--graph", str(root / "graph"), "--out",
                 str(root / "mgs")]) == 0
    for method in ("bc", "iql"):
        assert main(["baseline", "train", "--method", method, *common, "--out", str(root / method),
                     "--steps", "10", "--batch-size", "8"]) == 0
    cpu, _ = named_config("cpu", "block-rearrange")  # spatial slots (the shipped kind), tiny
    cfg = dataclasses.replace(
        cpu, image_size=16, conv_hidden=8, token_dim=16,
        spatial=dataclasses.replace(cpu.spatial, object_mass=16.0),
        slots=dataclasses.replace(cpu.slots, num_slots=4, iterations=2, slot_dim=12, z_dim=8,
                                  mlp_hidden=16),
        decoder=dataclasses.replace(cpu.decoder, hidden=8, layers=1),
        dynamics=dataclasses.replace(cpu.dynamics, layers=1, heads=2, hidden=16))
    model = build_model(cfg)
    model.set_background(torch.from_numpy(arrays["images"][:, 0]))
    model.dynamics.set_action_stats(torch.from_numpy(arrays["actions"].reshape(-1, 6).mean(0)),
                                    torch.from_numpy(arrays["actions"].reshape(-1, 6).std(0)))
    (root / "dslate").mkdir()
    torch.save(model.state_dict(), root / "dslate" / "model.pt")
    meta = {"format": FORMAT, "model": config_to_dict(cfg)}
    (root / "dslate" / "config.json").write_text(json.dumps(meta))
    # HA's and MGS's graphs on the (untrained) dSLATE's entities of the same videos
    chunks = dataset_chunks(ds, "dslate", 4, root / "dslate", progress=False)
    save_graph(build_graph(chunks, GraphConfig.for_env("block-rearrange", num_clusters=8)),
               root / "graph-dslate")
    assert main(["baseline", "build-mgs", *common, "--entities", "dslate", "--graph",
                 str(root / "graph-dslate"),
                 "--checkpoint", str(root / "dslate"), "--num-slots", "4", "--out",
                 str(root / "mgs-dslate")]) == 0
    return root


@pytest.mark.parametrize("method, entities",
                         [("rand", "oracle"), ("bc", "oracle"), ("iql", "oracle"),
                          ("mgs", "oracle"), ("mgs", "dslate"), ("mpc", "dslate")])
def test_each_method_runs_an_episode_through_the_harness(assets, method, entities):
    from ha_lab.eval.config import EvalConfig
    from ha_lab.eval.harness import evaluate
    from ha_lab.eval.methods import MethodSpec

    checkpoint = {"bc": assets / "bc", "iql": assets / "iql"}.get(method, assets / "dslate")
    suffix = "-dslate" if entities == "dslate" else ""
    options = {"mgs_graph": str(assets / f"mgs{suffix}")} if method == "mgs" else {}
    if method == "mpc":
        options = {"iterations": 3, "population": 50}
    spec = MethodSpec(method, "block-rearrange", entities=entities, num_slots=4,
                      graph=str(assets / f"graph{suffix}"),
                      checkpoint=str(checkpoint), options=options)
    config = EvalConfig(objects=(3,), episodes=2, seeds=1, workers=1, progress=False)
    (row,) = evaluate(spec, config)
    assert row["method"] == method and row["objects"] == 3 and 0.0 <= row["mean"] <= 1.0
    # the horizon: twice the fewest steps of a 3-object task
    assert 1 <= row["steps_mean"] <= 2 * 3
    if row.get("action_sources"):
        assert sum(row["action_sources"].values()) == pytest.approx(1.0, abs=1e-3)
    (again,) = evaluate(spec, config)  # episode seeds fix the result
    assert (again["mean"], again["steps_mean"]) == (row["mean"], row["steps_mean"])


def test_mgs_refuses_a_graph_of_other_entities_or_another_ha_graph(assets):
    from ha_lab.baselines.mgs import MGSMethod
    from ha_lab.eval.methods import MethodSpec

    with pytest.raises(ValueError, match="oracle entities, not dslate"):
        MGSMethod(MethodSpec("mgs", "block-rearrange", entities="dslate", num_slots=4,
                             graph=str(assets / "graph"),
                             checkpoint=str(assets / "dslate"),
                             options={"mgs_graph": str(assets / "mgs")}))
    with pytest.raises(ValueError, match="another HA graph"):
        MGSMethod(MethodSpec("mgs", "block-rearrange", entities="dslate", num_slots=4,
                             graph=str(assets / "graph"),
                             checkpoint=str(assets / "dslate"),
                             options={"mgs_graph": str(assets / "mgs-dslate")}))


def test_mgs_plans_between_seen_sets_and_never_binds_another_object_count(assets):
    """Frames of a dataset video bind and are joined by a path; a 4-object scene never binds."""
    from ha_lab.baselines.mgs import MGSMethod, entity_keys
    from ha_lab.eval.methods import MethodSpec
    from ha_sim_bridge.dataset import OfflineDataset
    from ha_sim_bridge.envs import make_env
    from ha_sim_bridge.oracle import dataset_entities

    spec = MethodSpec("mgs", "block-rearrange", entities="oracle", num_slots=5,
                      graph=str(assets / "graph"), options={"mgs_graph": str(assets / "mgs")})
    method = MGSMethod(spec)
    ds = OfflineDataset(assets / "data")
    arrays = ds.load(start=0, stop=1)
    video = dataset_entities(arrays, ds.meta["workspace_low"], ds.meta[
        "workspace_high"], num_slots=5, state="xy")[0]
    keys = entity_keys(method.ha_graph, video)  # [T, K]; the empty fifth slot drops out of the key
    result = method.graph.plan(keys[0], keys[2])
    if (keys[0] == keys[2]).all():
        assert result.status == "at_goal"
    else:
        assert result.status == "planned" and 1 <= result.path_length <= 2
    env = make_env("block-rearrange", num_objects=4)
    try:
        agent = method.make_agent(env, seed=0)
        obs, info = env.reset(seed=0)
        agent.reset(obs, info)
        action = agent.act(obs, info)
        assert agent.last.status == "unbound_current" and agent.last.source == "random"
        assert env.action_space.contains(action)
    finally:
        env.close()


def test_report_puts_every_method_side_by_side_with_the_paper(tmp_path):
    from ha_lab.reports.comparison import markdown_tables, write_comparison

    rows = [{"env": "block-rearrange", "method": m, "entities": e, "setting": "complete",
             "objects": n,
             "mean": 0.5, "se": 0.01, "episodes": 10, "seeds": 2, "wall_s": 4.0, "workers": 2}
            for m, e in (("ha", "oracle"), ("mgs", "dslate"), ("rand", "oracle"), ("bc", "oracle"))
            for n in (4, 5)]
    table = markdown_tables(rows)
    lines = [line for line in table.splitlines() if line.startswith("| ")]
    assert [line.split(" | ")[0]
            for line in lines[1:]] == ["| HA (ours) [oracle]", "| Rand", "| MGS [dslate]", "| BC"]
    # 4 s x 2 workers / 20 episodes
    assert "0.500 ± 0.010 (paper 0.94)" in lines[1] and "| 0.40 |" in lines[1]
    assert write_comparison(rows, tmp_path / "comparison.md").read_text().count("| BC |") == 1
    assert (tmp_path / "comparison.png").stat().st_size > 0


def test_report_prefers_the_measured_cpu_seconds_per_episode():
    from ha_lab.reports.comparison import markdown_tables

    base = {"env": "block-rearrange", "method": "mpc", "entities": "dslate", "setting": "complete",
            "mean": 0.1, "se": 0.01, "episodes": 10, "seeds": 2, "wall_s": 4.0, "workers": 2}
    rows = [base | {"objects": 4, "episode_cpu_s": 0.5},
            base | {"objects": 5, "episode_cpu_s": 0.9}]
    (line,) = [ln for ln in markdown_tables(rows).splitlines() if ln.startswith("| MPC")]
    assert line.endswith("| 0.70 |")  # the CPU seconds, not 4 s x 2 workers / 20 episodes = 0.40


def test_report_keeps_a_non_paper_preset_apart_from_the_paper_row():
    from ha_lab.reports.comparison import markdown_tables

    rows = [{"env": "tabletop-rearrange", "method": "ha", "entities": "oracle",
             "setting": "complete",
             "objects": 4, "mean": mean, "se": 0.0, "episodes": 10, "seeds": 1, "wall_s": 1.0,
             "preset": preset}
            for mean, preset in ((0.32, "paper"), (0.99, "extended"))]
    lines = [line for line in markdown_tables(rows).splitlines() if line.startswith("| HA")]
    assert lines == [line for line in lines if "(paper 0.64)" in line] and len(lines) == 2
    assert lines[0].startswith("| HA (ours) [oracle] | 0.320") and lines[1].startswith(
        "| HA (ours) [oracle] *preset extended* | 0.990")


def test_mpc_compiled_dynamics_fall_back_to_eager_once_when_the_compiler_fails(monkeypatch):
    from ha_lab.baselines import mpc

    def broken_compile(fn, **kwargs):
        def call(*args):
            raise RuntimeError("no C++ compiler\nsecond line")
        return call

    monkeypatch.setattr(mpc.torch, "compile", broken_compile)
    calls = []

    def eager(s, a):
        calls.append(len(s))
        return s + a[:, None, :1]

    predict = mpc.CompiledPredictor(eager)
    s, a = torch.zeros(3, 2, 1), torch.ones(3, 6)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
        out = predict(s, a)
    assert torch.equal(out,
                       torch.ones(3, 2, 1)) and predict.failure == "RuntimeError: no C++ compiler"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once: the second call runs eagerly in silence
        assert torch.equal(predict(s, a), out)
    assert calls == [3, 3]


def test_speed_options_leave_a_rows_variant_alone():
    from ha_lab.cli.eval import row_variant
    from ha_lab.eval.methods import MethodSpec

    spec = MethodSpec("mpc", "block-rearrange", entities="dslate",
                      options={"compile": True, "threads": 2})
    # the same measurement as without them: it lands in the same table row
    assert row_variant(spec) is None
    spec = MethodSpec("mpc", "block-rearrange", entities="dslate", graph="a/g",
                      options={"compile": True, "horizon": 2})
    assert row_variant(spec) == "horizon=2,graph=g"
