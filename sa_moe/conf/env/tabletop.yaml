# The LIBERO-like MuJoCo tabletop (sa_moe.plugins.envs): suites spatial | object | goal | long.
_plugin_: tabletop
suite: spatial
task: 0
image_size: 128
