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
