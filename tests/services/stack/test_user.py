"""The user of every run: goals in turn, reached by the planner's word and the ground truth,
sent again to a restarted planner."""

from __future__ import annotations

from services.stack.user import GoalSequence
from shared import messages as m


def truth(stamp: int, x: float, y: float) -> m.GroundTruth:
    return m.GroundTruth(header=m.Header(stamp=stamp, frame_id="odom"),
                         pose=m.Pose(position=m.Vector3(x=x, y=y)), terrain_class="asphalt",
                         region="lot")


def status(stamp: int, state: str = "driving", distance: float | None = 1.0) -> m.PlannerStatus:
    return m.PlannerStatus(header=m.Header(stamp=stamp), state=state, reason="",
                           distance_to_goal=distance)


def test_goals_in_turn_each_reached_by_the_planners_word_and_the_ground_truth():
    user = GoalSequence([(5, 0), (5, 5)])
    first = user.start(7)
    assert first is not None and (first.point.x, first.point.y, first.header.stamp) == (5, 0, 7)
    assert user.start(8) is None                                   # once
    user.on_truth(truth(9, 4.2, 0.0))                              # 0.8 m short
    assert user.on_status(status(10, "goal_reached")) is None and user.target == (5, 0)
    user.on_truth(truth(11, 4.7, 0.1))
    second = user.on_status(status(12, "goal_reached"))
    assert second is not None and (second.point.x, second.point.y) == (5, 5)
    assert not user.done
    user.on_truth(truth(13, 5.1, 4.8))
    assert user.on_status(status(14, "goal_reached")) is None
    assert user.done and user.reached_at == 14 and user.target is None


def test_a_restarted_planner_gets_its_goal_again_twice_a_second_until_it_shows_it():
    user = GoalSequence([(5, 0)])
    user.start(0)
    user.planner_restarted()
    sent = [s for s in range(0, 3_000_000_000, 50_000_000)
            if user.on_status(status(s, "idle", None)) is not None]
    assert sent == [550_000_000, 1_100_000_000, 1_650_000_000, 2_200_000_000, 2_750_000_000]
    assert user.on_status(status(3_000_000_000, "driving", 4.0)) is None and not user.resend
    assert user.said == ["the restarted planner has the goal (5, 0) again"]
