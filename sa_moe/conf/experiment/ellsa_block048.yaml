# @package _global_
# The time-block ablation: ELLSA with 0.48 s blocks (2 speech embeddings, both images, up to
# 4 text tokens, 5 action frames per block). 0.48 s, not 0.5 s: the speech encoder runs at 25 Hz.
defaults:
  - ellsa
  - override /layout: ellsa_048s

name: ellsa_block048
