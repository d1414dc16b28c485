# @package _global_
# The paper's dense baseline: one expert processes every modality. The paper reports it
# initialised from the speech expert (default) and from the action expert:
#   sa-moe describe experiment=dense experts.dense.source=univla_libero
defaults:
  - /expert@experts.dense: speech_llm
  - /encoder@encoders.speech: mamba_streaming
  - /encoder@encoders.speech_frontend: speech_frontend

name: dense
model:
  experts: [dense]
layout:
  variant: dense
encoders:
  speech_frontend:
    _refs_:
      expert: experts.dense
# One vocabulary holds everything, so the ranges are laid out explicitly (sa_moe.build proves them
# disjoint): text ids [0, 1173) and the special tokens after them, image ids [1216, 1471], FAST
# ids [1536, 2559] (FAST id f -> 2559 - f). The tiny dense expert gets 2560 ids for that; at
# size=paper set vocab.image_offset / vocab.fast_last_id to free rows of the checkpoint.
size:
  models:
    speech_llm:
      vocab_size: 2560
vocab:
  image_offset: 1216
  fast_last_id: 2559
