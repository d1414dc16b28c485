# sa-moe primary config. Pick an experiment (no `+` needed) and a size:
#   sa-moe describe experiment=ellsa_sva size=tiny
#   sa-moe describe -m experiment=ellsa,ellsa_sva,ellsa_sta      (Hydra multirun)
#
# Convention: a config node that names a plugin carries `_plugin_: <registered name>`; its other
# keys are that plugin's parameters (`sa-moe plugins` lists the names). Only sa_moe.build.build()
# resolves those names. LLM experts (expert/*.yaml) name a checkpoint `source:` instead: a local
# directory `paths.<source>` at size=paper, a HF config `size.models.<source>` at size=tiny.
defaults:
  - _self_
  - size: tiny
  - layout: ellsa_1s
  - train: stage2
  - env: tabletop
  - experiment: null

# which experiment was composed (each experiment sets it)
name: null
seed: 0

# Local checkpoint directories for size=paper (save_pretrained format; nothing is downloaded).
paths:
  speech_llm: null       # Llama-3.1-8B-Instruct
  univla_libero: null    # UniVLA (Emu3-Base) fine-tuned for LIBERO
  univla_calvin: null    # UniVLA fine-tuned for CALVIN
  speech_encoder: null   # the streaming speech encoder's weights
  image_tokenizer: null  # Emu3 VQ-VAE
  action_tokenizer: null # a fitted FAST tokenizer directory

model:
  experts: []            # expert names in route order (route id = index); set by the experiment

experts: {}              # name -> expert/*.yaml
modalities: {}           # name -> modality/*.yaml
tokenizers:              # name -> tokenizer/*.yaml
  text: ${size.text_tokenizer}
encoders: {}             # name -> encoder/*.yaml

hydra:
  job:
    chdir: false
