# The CALVIN-like PyBullet play table (sa_moe.plugins.envs): 34 tasks, chains of 5; cameras
# rgb_static 200 px and rgb_gripper 84 px (CALVIN's) unless image_size is given.
_plugin_: playtable
task: open_drawer
