"""scripts/drawer_open_poses.py: the expert's pull pose it reads, which README's plateau figure stands beside."""
from tests.scripts import load_script


def test_the_expert_pulls_with_its_rear_finger_behind_the_handle_and_the_fingers_open():
    poses = load_script("drawer_open_poses")
    pose, images = poses.expert_pull(seed=1)
    assert pose["opening"] > 0.95  # the scripted expert holds the gripper open
    assert pose["hand"][1] < 0 < pose["rear_tip"][1]  # hand in front of the handle, rear finger tip behind it
    assert pose["front_tip"][1] < pose["hand"][1]
    assert set(images) == set(poses.VIEWS) and all(image.shape == (360, 360, 3) for image in images.values())
    assert all(image.std() > 10 for image in images.values())  # a scene, not a blank frame
