# Stage 1 at size=tiny (tests, the tiny pipeline): one expert alone (train.expert=speech ->
# experiment=speech_alone on ASR and spoken QA; train.expert=action -> action_alone on
# text-conditioned manipulation). At tiny size everything starts from RANDOM weights, so the base,
# all embedding rows and the speech encoder train too (a stand-in for the pretraining the paper
# starts from: Llama-3.1-8B-Instruct, a pretrained encoder, UniVLA), with LoRA and the adapter on
# top so the later stages see the paper's structure. Kinds: sa_moe/model/lora.py (KINDS).
stage: 1
trainable: [base, embeddings, lora, adapter, encoder]
frozen: []
tasks: {asr: 1.0, spoken_qa: 1.0}
optimizer:
  name: adamw
  lr: 1.0e-3
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.1
  decay: constant
  min_lr_ratio: 0.0
batch_size: 4
micro_batch_size: 4
max_steps: 40
max_grad_norm: 1.0
precision: fp32
bucket_batches: 4
