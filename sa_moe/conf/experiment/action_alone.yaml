# @package _global_
# The action expert alone (stage 1 stand-in for UniVLA's pretraining at tiny/small size:
# text-conditioned manipulation): the instruction as text ids, both cameras, FAST actions out.
# The action expert then shares the text tokenizer, so the image ids move above the text ids and
# the special tokens (sa_moe.build proves the ranges disjoint).
defaults:
  - /expert@experts.action: univla_libero
  - override /layout: action_alone_1s

name: action_alone
model:
  experts: [action]
modalities:
  speech: null
vocab:
  image_offset: 1280
  fast_last_id: null
