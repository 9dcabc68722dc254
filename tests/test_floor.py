import numpy as np

from phygile.robot.floor import floor_metrics, skating_ratio
from phygile.robot.kinematics import forward_kinematics, lowest_point


def _standing(robot, t=50):
    q = np.zeros((t, 36))
    q[:, 3] = 1.0
    q[:, 2] = 0.792
    kin = forward_kinematics(robot, q[:1], with_geoms=True)
    q[:, 2] -= lowest_point(robot, kin)[0]  # lowest point exactly on the floor
    return q


def test_flat_stand_is_clean(robot):
    m = floor_metrics(robot, _standing(robot), 50.0)
    assert m.penetration_mm < 1e-6 and m.floating_mm < 1e-6 and m.skating_ratio == 0.0


def test_sunk_and_lifted(robot):
    q = _standing(robot)
    q[:, 2] -= 0.01
    assert abs(floor_metrics(robot, q, 50.0).penetration_mm - 10.0) < 1e-3
    q[:, 2] += 0.03
    m = floor_metrics(robot, q, 50.0)
    assert abs(m.floating_mm - 15.0) < 1e-3 and m.penetration_mm == 0.0


def test_dragged_foot_skates(robot):
    q = _standing(robot, 100)
    q[:, 0] = np.arange(100) / 50.0 * 1.0  # whole robot slides at 1 m/s on the floor
    assert floor_metrics(robot, q, 50.0).skating_ratio > 0.99
    assert floor_metrics(robot, q, 50.0, speed_threshold=2.0).skating_ratio == 0.0


def test_skating_ignores_lifted_feet():
    feet = np.zeros((10, 2, 3))
    feet[:, :, 0] = np.arange(10)[:, None] * 0.1  # 5 m/s at 50 fps
    feet[:, :, 2] = 0.2
    assert skating_ratio(feet, 50.0) == 0.0
