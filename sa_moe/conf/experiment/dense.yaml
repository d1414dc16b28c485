# @package _global_
# The paper's dense baseline: one expert processes every modality. The paper reports it
# initialised from the speech expert (default) and from the action expert:
#   sa-moe describe experiment=dense experts.dense.source=univla_libero
defaults:
  - /expert@experts.dense: speech_llm
  - /encoder@encoders.speech: mamba_streaming
  - /modality@modalities.speech: speech

name: dense
model:
  experts: [dense]
layout:
  variant: dense
modalities:
  speech:
    _refs_:
      expert: experts.dense
