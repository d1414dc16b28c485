# A CPU-sized stage-2 run for tests and the default at size=tiny. At tiny size the experts start
# from RANDOM weights, so LoRA on a frozen random base would learn little: this recipe trains the
# base and all embedding rows too (a stand-in for the pretraining the paper starts from), with
# LoRA and the speech adapter on top. The (random) speech encoder stays frozen, as in the paper's
# stage 2, so its outputs come from the token cache: training it through the streaming encoder
# would cost about 70% of a step here (add `encoder` to trainable to do it anyway). Same
# optimiser as the paper; batch, steps and warm-up sized for 2 CPU cores.
stage: 2
trainable: [base, embeddings, lora, adapter]
frozen: [encoder]
tasks: {asr: 1.0, spoken_qa: 1.0, speech_manipulation: 1.0}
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
batch_size: 2
micro_batch_size: 2
max_steps: 50
max_grad_norm: 1.0
precision: fp32
bucket_batches: 4
