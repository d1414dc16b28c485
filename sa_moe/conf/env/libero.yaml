# The real LIBERO through its adapter (optional extra: pip install LIBERO + robosuite 1.4; see
# docs). OpenVLA's protocol: 10 no-op steps, initial state seed % 50, 220/280/300/520 step limits.
_plugin_: libero
suite: spatial
task: 0
image_size: 128
