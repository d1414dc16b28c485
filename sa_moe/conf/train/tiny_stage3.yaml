# Stage 3 at size=tiny (tests, the tiny pipeline): the speech output (connector + unit LM +
# unit-to-mel decoder) trains from random weights, the experts frozen (normally those of a tiny
# stage-2 run: train.init=RUN). Needs speech_output=embedded. The tasks are those whose episodes
# speak an answer (the paper: the mixture minus speech-conditioned manipulation, which answers
# nothing). Kinds: sa_moe/model/lora.py (KINDS).
stage: 3
trainable: [synthesizer_connector, synthesizer]
frozen: [encoder, base, embeddings, new_token_rows, lora, adapter]
tasks: {spoken_qa: 1.0, speaking_while_acting: 1.0, context_vqa: 1.0, defective_instruction: 1.0, barge_in: 1.0}
optimizer:
  name: adamw
  lr: 3.0e-3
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
mel_weight: 1.0
