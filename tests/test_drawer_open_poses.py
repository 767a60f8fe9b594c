"""scripts/drawer_open_poses.py: the expert's pull pose it reads, which README's plateau figure stands beside."""
from tests.scripts import load_script


def test_the_expert_pulls_with_its_rear_finger_behind_the_handle_and_the_fingers_open():
    poses = load_script("drawer_open_poses")
    pose, images = poses.expert_pull(seed=1)
    assert pose["opening"] > 0.95  # the scripted expert holds the gripper open
    assert pose["hand"][1] < 0 < pose["rear_tip"][1]  # hand in front of the handle, rear finger tip behind it
    assert pose["front_tip"][1] < pose["hand"][1]
    assert pose["pulled"] and 0 < pose["step"] < 500  # stopped at the pull, not at the episode's end
    assert set(images) == set(poses.VIEWS) and all(image.shape == (360, 360, 3) for image in images.values())
    assert all(image.std() > 10 for image in images.values())  # a scene, not a blank frame


def test_a_policy_is_read_where_it_first_moves_the_drawer_or_at_the_step_given():
    poses = load_script("drawer_open_poses")
    env = poses.make_gym_env(poses.TASK, 1)
    expert = poses.expert_policy_class(poses.TASK)()
    pull = poses.step_until_pull(env, expert.get_action, seed=1, max_steps=500)
    assert pull["pulled"]
    early = poses.step_until_pull(env, expert.get_action, seed=1, max_steps=pull["step"] - 1)
    assert not early["pulled"] and early["step"] == pull["step"] - 1  # stopped at the step given, drawer not yet moved
    still = poses.step_until_pull(env, lambda observation: 0 * expert.get_action(observation), seed=1, max_steps=30)
    assert (still["step"], still["pulled"]) == (30, False)  # a hand at rest never moves the drawer
