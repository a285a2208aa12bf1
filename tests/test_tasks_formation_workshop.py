"""Formation errors (eqs. 47-48) and station tours (Sec. VIII-A): known answers,
sequencing and completion detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.errors import ConfigError
from agent.tasks import (
    FormationTask,
    Station,
    StationTour,
    Task,
    formation_error,
    standoff_error,
    wrap_angle,
)

# --------------------------------------------------------------------------- formation


def test_leader_error_is_goal_error_plus_offset_errors_eq47() -> None:
    # leader at (1, 1), goal (0, 0); neighbours 1 at (0, 2) with f_01 = (1, -1) and
    # 2 at (1, 3) with f_02 = (0, -1):
    # e = (1, 1) + [(1, 1) - (0, 2) - (1, -1)] + [(1, 1) - (1, 3) - (0, -1)]
    #   = (1, 1) + (0, 0) + (0, -1) = (1, 0)
    task = FormationTask(offsets=((1, (1.0, -1.0)), (2, (0.0, -1.0))), target=(0.0, 0.0),
                         goal=(0.0, 0.0))
    status = task.evaluate(np.array([1.0, 1.0]), {1: np.array([0.0, 2.0]),
                                                  2: np.array([1.0, 3.0])})
    assert np.allclose(status.e, [1.0, 0.0])
    assert task.is_leader and task.peers == (1, 2) and task.links == (1, 2)
    assert not status.done and status.u_bar is None


def test_follower_error_is_the_sum_of_offset_errors_eq48() -> None:
    # follower at (2, 0) with neighbours 0 at (0, 0), f_10 = (1, 0), and 3 at (2, 2),
    # f_13 = (0, -1): e = (2, 0) - (1, 0) + (0, -2) - (0, -1) = (1, -1)
    task = FormationTask(offsets=((0, (1.0, 0.0)), (3, (0.0, -1.0))), target=(1.0, 0.0))
    status = task.evaluate(np.array([2.0, 0.0, 0.3]), {0: np.zeros(2),
                                                       3: np.array([2.0, 2.0])})
    assert np.allclose(status.e, [1.0, -1.0])
    assert not task.is_leader
    expected = formation_error(np.array([2.0, 0.0]), np.array([[0.0, 0.0], [2.0, 2.0]]),
                               np.array([[1.0, 0.0], [0.0, -1.0]]))
    assert np.allclose(expected, status.e)


def test_formation_errors_vanish_exactly_in_the_target_formation() -> None:
    targets = {0: (0.0, 0.0), 1: (-0.6, 0.5), 2: (-0.6, -0.5), 3: (-1.2, 0.0)}
    edges = [(0, 1), (0, 2), (1, 3), (2, 3)]
    for i, p in targets.items():
        nbrs = [b for a, b in edges if a == i] + [a for a, b in edges if b == i]
        task = FormationTask(
            offsets=tuple((j, (p[0] - targets[j][0], p[1] - targets[j][1])) for j in nbrs),
            target=p, goal=p if i == 0 else None)
        status = task.evaluate(np.array(p), {j: np.array(targets[j]) for j in nbrs})
        assert np.allclose(status.e, 0.0) and status.done


def test_formation_leaves_out_a_neighbour_not_heard_from() -> None:
    task = FormationTask(offsets=((1, (1.0, 0.0)), (2, (0.0, 1.0))), target=(0.0, 0.0))
    status = task.evaluate(np.array([0.0, 0.0]), {1: np.array([-2.0, 0.0])})
    assert np.allclose(status.e, [1.0, 0.0])


@pytest.mark.parametrize("bad", [
    {"offsets": (), "target": (0.0, 0.0)},                       # follower without peers
    {"offsets": ((1, (0.0, 0.0)), (1, (1.0, 0.0))), "target": (0.0, 0.0)},
    {"offsets": ((1, (0.0, math.nan)),), "target": (0.0, 0.0)},
    {"offsets": ((1, (0.0, 0.0)),), "target": (0.0, 0.0), "tolerance": 0.0},
])
def test_bad_formation_tasks_fail_at_construction(bad: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        FormationTask(**bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- stations
STATION = Station(name="A", center=(0.0, 0.0), radius=2.0)


@pytest.mark.parametrize(("p", "e"), [((3.0, 4.0), (1.8, 2.4)),    # (5 - 2) * (0.6, 0.8)
                                      ((0.5, 0.0), (-1.5, 0.0)),   # inside the circle
                                      ((0.0, -2.0), (0.0, 0.0)),   # on it
                                      ((0.0, 0.0), (-2.0, 0.0))])  # at the centre: +x
def test_standoff_error_known_answers(p: tuple[float, float], e: tuple[float, float]) -> None:
    assert np.allclose(standoff_error(np.array(p), STATION), e)


def test_wrap_angle() -> None:
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_angle(0.25) == pytest.approx(0.25)


def _tour(first: int = 0) -> StationTour:
    stations = (Station(name="A", center=(0.0, 0.0), radius=0.5),
                Station(name="B", center=(3.0, 0.0), radius=0.5),
                Station(name="C", center=(3.0, 3.0), radius=0.5))
    return StationTour(stations, first=first, tolerance=0.05, heading_tolerance=0.1)


def test_heading_input_turns_towards_the_workpiece_across_pi() -> None:
    tour = _tour()
    # robot left of A at (-1, 0): theta_r = 0; heading 3.0 -> turn by -0.8 * 3.0
    status = tour.evaluate(np.array([-1.0, 0.0, 3.0]), {})
    assert status.u_bar is not None
    assert np.allclose(status.u_bar, [0.0, 0.0, -0.8 * 3.0])
    # robot right of A at (1, 0): theta_r = pi; heading -3.0 is 0.1416 rad past -pi:
    # the short way round is negative (wrap), not -0.8 * (-3.0 - pi)
    status = tour.evaluate(np.array([1.0, 0.0, -3.0]), {})
    assert status.u_bar is not None
    assert status.u_bar[2] == pytest.approx(-0.8 * wrap_angle(-3.0 - math.pi))
    assert status.u_bar[2] < 0 and abs(status.u_bar[2]) < 0.8


def test_a_visit_needs_the_circle_and_the_heading() -> None:
    tour = _tour()
    on_circle_wrong_heading = np.array([-0.5, 0.0, 1.0])
    status = tour.evaluate(on_circle_wrong_heading, {})
    assert status.tasks_done == 0 and tour.station.name == "A"
    off_circle_right_heading = np.array([-0.6, 0.0, 0.0])
    assert tour.evaluate(off_circle_right_heading, {}).tasks_done == 0
    status = tour.evaluate(np.array([-0.52, 0.0, 0.05]), {})  # within both tolerances
    assert status.tasks_done == 1 and tour.station.name == "B"
    assert not status.done
    # the returned error is already the next station's: B is 3.52 m away, R = 0.5
    assert np.allclose(status.e, [-3.02, 0.0])


def test_stations_are_visited_in_order_and_the_tour_wraps() -> None:
    tour = _tour(first=1)
    names = []
    for _ in range(4):
        st = tour.station
        names.append(st.name)
        # stand on the circle on the side of -x, facing the centre (heading 0)
        x = np.array([st.center[0] - st.radius, st.center[1], 0.0])
        tour.evaluate(x, {})
    assert names == ["B", "C", "A", "B"]
    assert tour.completed == 4


@pytest.mark.parametrize(("names", "first"), [(("A",), 0), (("A", "A", "B"), 0),
                                             (("A", "B", "A"), 2)])  # the last wraps to A
def test_a_visit_counts_again_only_after_leaving_and_coming_back(
        names: tuple[str, ...], first: int) -> None:
    by_name = {s.name: s for s in _tour().stations}
    tour = StationTour(tuple(by_name[n] for n in names), first=first, tolerance=0.05,
                       heading_tolerance=0.1)
    at_a = np.array([-0.5, 0.0, 0.0])  # on A's stand-off circle, facing its workpiece
    standing = [tour.evaluate(at_a, {}).tasks_done for _ in range(5)]
    assert standing == [1, 1, 1, 1, 1]
    tour.evaluate(np.array([-0.7, 0.0, 0.0]), {})  # it leaves A's band ...
    again = [tour.evaluate(at_a, {}).tasks_done for _ in range(5)]  # ... and comes back
    assert again == [2, 2, 2, 2, 2]


def test_a_tour_fits_the_task_protocol_without_peers() -> None:
    task: Task = _tour()
    assert task.peers == () and task.links == ()


@pytest.mark.parametrize("bad", [{"stations": ()}, {"first": 3},
                                 {"tolerance": 0.0}, {"heading_gain": -1.0}])
def test_bad_tours_fail_at_construction(bad: dict[str, object]) -> None:
    kwargs: dict[str, object] = {"stations": (STATION,), **bad}
    with pytest.raises(ConfigError):
        StationTour(**kwargs)  # type: ignore[arg-type]
