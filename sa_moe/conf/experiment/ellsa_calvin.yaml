# @package _global_
# ELLSA for CALVIN (paper appendix): the SPEAR-based speech expert (here: the causal Transformer
# encoder plugin, our stand-in for the causal Zipformer) with a CALVIN-specific UniVLA action
# expert, on the CALVIN-like play table. FAST for CALVIN: scale 50, vocab 1024.
defaults:
  - /expert@experts.speech: speech_llm
  - /expert@experts.action: univla_calvin
  - /encoder@encoders.speech: causal_transformer
  - /encoder@encoders.speech_frontend: speech_frontend
  - override /env: playtable

name: ellsa_calvin
model:
  experts: [speech, action]
layout:
  variant: two
