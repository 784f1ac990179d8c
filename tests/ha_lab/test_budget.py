"""The error budget (issue #26): slot-to-object matching, place keys, and the attribution of a
differing dSLATE step to the first stage that went wrong."""
import numpy as np
import pytest

from ha_lab.budget.attribution import OUTCOMES, STAGES, View, attribute, same_key, slot_objects


def _view(n=3, source="edge", chosen=0, aligned=None, cur=None, goal=None, satisfied=None,
          possible=None, blocked=None, needs=None, needed_by=None) -> View:
    return View(source, chosen,
                np.ones(n, bool) if aligned is None else np.asarray(aligned, bool),
                list(range(n)) if cur is None else cur,
                [10 + o for o in range(n)] if goal is None else goal,
                np.zeros(n, bool) if satisfied is None else np.asarray(satisfied, bool),
                np.ones(n, bool) if possible is None else np.asarray(possible, bool),
                [()] * n if blocked is None else blocked,
                np.zeros(n, np.int64) if needs is None else np.asarray(needs),
                np.zeros(n, np.int64) if needed_by is None else np.asarray(needed_by))


#: the oracle's moves: object o to the place 10 + o (its goal node's key)
REF = [(0, 10), (1, 11), (2, 12)]


def test_slot_objects_gives_each_object_its_most_attending_slot():
    masks = np.eye(3, 6)  # object o covers token o
    attn = np.zeros((4, 6))
    attn[2, 0] = attn[0, 1] = 0.9  # slot 2: object 0, slot 0: object 1
    attn[0, 2] = 0.8  # slot 0 also wins object 2: it stands for no one object
    attn[1, 2] = 0.1
    assert slot_objects(attn, masks).tolist() == [-2, -1, 0, -1]


def test_same_key_compares_cells_exactly_and_points_within_the_tolerance():
    assert same_key(3, 3, 0.05) and not same_key(3, 4, 0.05)
    assert same_key((1, 2), (1, 2), 0.05) and not same_key((1, 2), (1, 3), 0.05)
    assert same_key(np.array([0.0, 0.0]), np.array([0.03, 0.04]), 0.05)
    assert not same_key(np.array([0.0, 0.0]), np.array([0.03, 0.05]), 0.05)
    assert not same_key(None, 3, 0.05) and not same_key(None, None, 0.05)


def test_a_move_the_oracle_could_make_is_the_same_whatever_the_stages_say():
    d = _view(chosen=1, aligned=[True, False, True])
    assert attribute(d, _view(), (1, 11), "edge", REF, 0.05) == ("same", "")
    # another object to that place, or that object elsewhere, differs
    assert attribute(_view(chosen=1), _view(), (1, 12), "edge", REF, 0.05)[0] != "same"
    assert attribute(_view(chosen=1), _view(), (2, 11), "edge", REF, 0.05)[0] != "same"


def test_no_reference_where_the_oracle_falls_back_to_a_random_action():
    assert attribute(_view(), _view(), (0, 99), "random", [], 0.05) == ("no-reference", "")


@pytest.mark.parametrize("change, stage", [
    ({"aligned": [False, True, True]}, "align"),
    ({"chosen": -1}, "align"),  # the constraint's slot covers no one object
    ({"cur": [5, 1, 2]}, "bind-current"),
    ({"goal": [15, 11, 12]}, "bind-goal"),
    ({"aligned": [False, True, True], "cur": [5, 1, 2]}, "align"),  # the first stage wins
    ({"cur": [5, 1, 2], "goal": [15, 11, 12]}, "bind-current"),
])
def test_a_differing_edge_step_goes_to_the_first_stage_that_differs(change, stage):
    d = _view(**({"chosen": 0} | change))
    assert attribute(d, _view(), (0, 13), "edge", REF, 0.05)[0] == stage


def test_align_says_whether_the_slot_covers_no_object_or_another_one():
    d = _view(chosen=-1)
    assert attribute(d, _view(), (0, 13), "edge", REF, 0.05)[1] == "goal slot covers no one object"
    d = _view(aligned=[False, True, True])
    assert attribute(d, _view(), (0, 13), "edge", REF,
                     0.05)[1] == "paired with another object's slot"


def test_agreeing_entities_split_into_select_filter_and_edge_action():
    d = _view(chosen=0)
    # the oracle sees constraint 0 satisfied: choosing it at all was the error
    assert attribute(d, _view(satisfied=[True, False, False], possible=[False, True, True]),
                     (0, 10), "edge", REF[1:], 0.05) == ("select-constraint", "")
    # pending for the oracle, but its filters forbid it now
    o = _view(possible=[False, True, True], blocked=[("precondition", "settled"), (), ()],
              needs=[2, 0, 0])
    stage, detail = attribute(d, o, (0, 10), "edge", REF[1:], 0.05)
    assert stage == "filter"
    assert "precondition+settled" in detail and "fewer preconditions" in detail
    assert "context" not in detail and "fewer nodes" not in detail
    # rejected as a support that the dSLATE graph does not know it is
    o = _view(possible=[False, True, True], blocked=[("support",), (), ()], needed_by=[3, 0, 0])
    stage, detail = attribute(d, o, (0, 10), "edge", REF[1:], 0.05)
    assert "by support" in detail and "precondition of fewer nodes" in detail
    assert "fewer preconditions" not in detail
    # ... where dSLATE also sees another entity elsewhere
    stage, detail = attribute(_view(chosen=0, cur=[0, 7, 2]), o, (0, 10), "edge", REF[1:], 0.05)
    assert (stage, "context differs" in detail) == ("filter", True)
    # allowed for both: the action itself (a wrong landing, or a pick of another object)
    assert attribute(d, _view(), (0, 13), "edge", REF, 0.05) == ("edge-action", "place")
    assert attribute(d, _view(), (-1, 10), "edge", REF, 0.05) == ("edge-action", "pick")
    assert attribute(d, _view(), (0, "no-op"), "edge", REF, 0.05) == ("edge-action",
                                                                       "place refused")
    # tabletop: x-y points, the same within the tolerance
    pts = [np.array([0.1 * o, 0.0]) for o in range(3)]
    o = _view(cur=pts, goal=[p + 1 for p in pts])
    d = _view(chosen=0, cur=[p + 0.01 for p in pts], goal=[p + 1 for p in pts])
    ref = [(x, p + 1) for x, p in enumerate(pts)]
    assert attribute(d, o, (0, pts[0] + 1.03), "edge", ref, 0.05) == ("same", "")
    assert attribute(d, o, (0, pts[0] + 1.1), "edge", ref, 0.05) == ("edge-action", "place")


def test_against_a_make_room_oracle_an_edge_move_was_not_allowed():
    o = _view(possible=[False, False, False], blocked=[("support",)] * 3)
    assert attribute(_view(chosen=2), o, (2, 12), "room", [(1, 20)], 0.05)[0] == "filter"


def test_a_dslate_fallback_where_the_oracle_had_constraints_goes_to_the_earliest_cause():
    o = _view(possible=[False, True, True])
    # candidate 1 lost to a bind, candidate 2 to the filter: the bind is earlier
    d = _view(source="room", chosen=0, cur=[0, 9, 2], possible=[False, False, False])
    assert attribute(d, o, (0, 20), "edge", REF[1:], 0.05) == ("bind-current", "dslate room")
    d = _view(source="random", chosen=-1, possible=[False, False, False])
    assert attribute(d, o, (-1, 20), "edge", REF[1:], 0.05) == ("filter", "dslate random")
    # both fell back, to different moves
    assert attribute(d, _view(possible=[False] * 3), (-1, 20), "room", [(1, 21)],
                     0.05) == ("fallback", "dslate random")


def test_the_outcomes_are_the_stages_between_same_and_no_reference():
    assert OUTCOMES == ("same",) + STAGES + ("no-reference",)
    assert STAGES.index("align") < STAGES.index("bind-current") < STAGES.index("filter")


def test_oracle_control_scored_against_itself_never_differs():
    """The whole trace on a real env: the oracle graph and entities on both paths."""
    from ha_lab.budget.episodes import BudgetAgent
    from ha_lab.eval.harness import episode_seed, run_episode
    from ha_lab.eval.methods import MethodSpec, build_method
    from ha_sim_bridge.envs import make_env

    env = make_env("block-stack", num_objects=4)
    try:
        spec = MethodSpec("ha", "block-stack", "oracle", options={"preset": "extended"})
        a, b = build_method(spec), build_method(spec)
        outcomes = []
        for e in range(3):
            s = episode_seed(1, 4, 0, e)
            agent = BudgetAgent(a.make_agent(env, s), b.make_agent(env, s), env)
            run_episode(env, agent, s)
            outcomes += [st["outcome"] for st in agent.steps]
    finally:
        env.close()
    assert outcomes and set(outcomes) == {"same"}


def test_a_move_lands_where_the_env_puts_the_object():
    from ha_lab.budget.attribution import move_of
    from ha_sim_bridge.envs import make_env

    env = make_env("block-stack", num_objects=3)
    try:
        env.reset(options={"start": ((0, 1), (2,), (), ()), "goal": ((0,), (1,), (2,), ()),
                           "constrained": np.ones(3, bool)})
        pos = env.task.positions.copy()

        def act(obj, column, level):
            return env.make_action(pos[obj], env.cell_centre(column, level))

        # columns 0: cubes 0, 1; 1: cube 2. Any free level of a column lands on its top; a held
        # level, or the cube's own column, is refused
        assert move_of(env, pos, act(1, 3, 0)) == move_of(env, pos, act(1, 3, 2)) == (1, 3)
        assert move_of(env, pos, act(1, 1, 0)) == (1, "no-op")  # cube 2 holds it
        assert move_of(env, pos, act(1, 1, 1)) == (1, 1)
        assert move_of(env, pos, act(1, 0, 3)) == (1, "no-op")
    finally:
        env.close()
