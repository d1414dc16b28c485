name: ellsa
seed: 0
paths:
  speech_llm: null
  univla_libero: null
  univla_calvin: null
  speech_encoder: null
  image_tokenizer: null
  action_tokenizer: null
  calvin_dataset: null
model:
  experts:
  - speech
  - action
experts:
  speech:
    source: speech_llm
    description: Llama-3.1-8B-Instruct (speech and text)
    lora:
      rank: 8
      alpha: 8
      dropout: 0.05
      target_modules:
      - q_proj
      - k_proj
      - v_proj
  action:
    source: univla_libero
    description: UniVLA / Emu3-Base for LIBERO (vision and action)
    lora:
      rank: 8
      alpha: 8
      dropout: 0.05
      target_modules:
      - q_proj
      - k_proj
      - v_proj
modalities:
  speech:
    _plugin_: speech
    _refs_:
      frontend: encoders.speech_frontend
  image:
    _plugin_: image
    _refs_:
      tokenizer: tokenizers.image
    cameras:
      image_front: front
      image_wrist: wrist
      image: null
    offset: 1024
  text:
    _plugin_: text
    _refs_:
      tokenizer: tokenizers.text
  action:
    _plugin_: action
    _refs_:
      tokenizer: tokenizers.action
    last_id: null
    constrain: true
encoders:
  speech:
    _plugin_: mamba_streaming
    preset: tiny
  speech_frontend:
    _plugin_: speech_frontend
    _refs_:
      encoder: encoders.speech
      expert: experts.speech
    block:
      _target_: sa_moe.plugins.speech.frontend.SpeechBlockSpec
      block_seconds: 1.0
      embeddings_per_block: 5
    freeze_encoder: true
tokenizers:
  text:
    _plugin_: default_text
  image:
    _plugin_: default_vqvae
  action:
    _plugin_: default_fast
vocab:
  image_offset: 1024
  fast_last_id: null
voice:
  _plugin_: espeak
speech_output:
  _plugin_: embedded_units
  hidden_size: ${expert:speech,hidden_size}
  text_vocab: ${expert:speech,vocab_size}
  connector_hidden: null
  lm:
    d_model: 256
    layers: 4
    heads: 4
    ff: 1024
    context: 1024
  decoder_hidden: 256
  decoder_context: 2
  max_units_per_chunk: 100
  n_iter: 32
  temperature: 0.0
  seed: 0
  block_seconds: 1.0
  codebook: null
  weights: null
  _refs_:
    tokenizer: tokenizers.text
out: /work/regen/runs/ship2/stage3
checkpoint: auto
task: null
split: null
episodes: null
seed_offset: null
tasks: null
data:
  command: null
  path: null
  tasks: null
  params:
    speech_manipulation:
      suites:
      - goal
      tasks:
      - 0
    speaking_while_acting:
      suites:
      - goal
      tasks:
      - 0
    barge_in:
      suites:
      - goal
      tasks:
      - 0
  split: train
  episodes: 100
  seed_offset: 0
  workers: auto
  image_size: 64
  progress: true
  json: false
  sample: 20
  key_map: auto
  out_of_range: refuse
train:
  data:
  - /work/regen/runs/ship2/data/train
  val_data:
  - /work/regen/runs/ship2/data/validation
  episodes: 8
  val_episodes: 4
  cache: auto
  init: /work/regen/runs/ship2/stage2
  resume: auto
  log_every: 1
  save_every: 250
  keep: 2
  val_every: 250
  progress: false
  device: auto
  threads: auto
  strategy: auto
  trust_dcp: false
  tensorboard: false
  expert: null
  history: mask
  stage: 3
  trainable:
  - synthesizer_connector
  - synthesizer
  frozen:
  - encoder
  - base
  - embeddings
  - new_token_rows
  - lora
  - adapter
  tasks:
    spoken_qa: 1.0
    speaking_while_acting: 1.0
    context_vqa: 1.0
    defective_instruction: 1.0
    barge_in: 1.0
  optimizer:
    name: adamw
    lr: 0.003
    betas:
    - 0.9
    - 0.95
    eps: 1.0e-08
    weight_decay: 0.0
  schedule:
    name: linear_warmup
    warmup_fraction: 0.1
    decay: constant
    min_lr_ratio: 0.0
  batch_size: 4
  micro_batch_size: 4
  max_steps: 300
  max_grad_norm: 1.0
  precision: fp32
  bucket_batches: 4
  mel_weight: 1.0
run:
  seconds: 20
  instruction_at: 0.2
  events: []
  backend: incremental
  context_blocks: 120
  task: default
  temperature: 0.0
  max_action_tokens: 64
  image_size: 64
  actions_per_second: 10
  pace: false
  threads: auto
  progress: true
  out_dir: null
eval:
  tasks: null
  split: test
  episodes: 10
  seed_offset: 0
  policy: model
  judge: containment
  asr_judge: null
  params: null
  workers: auto
  resume: true
  max_seconds: null
  image_size: 64
  backend: incremental
  context_blocks: 120
  temperature: 0.0
  max_action_tokens: 64
  actions_per_second: 10
  threads: auto
  progress: true
  plots: true
  export: []
pipeline:
  steps:
  - data
  - stage1
  - stage2
  - stage3
  - export
  - eval
  data_dir: null
  tasks:
    asr: 1
    spoken_qa: 1
    speech_manipulation: 2
    speaking_while_acting: 1
    context_vqa: 1
    defective_instruction: 1
    barge_in: 1
  episodes: 160
  val_episodes: 16
  recipes:
    stage1: auto
    stage2: auto
    stage3: auto
  max_steps:
    stage1: null
    stage2: null
    stage3: null
  eval_episodes: 10
  eval_tasks: null
  progress: true
serve:
  host: 127.0.0.1
  port: 8765
  allow_remote: false
  token: null
  origins: []
  max_sessions: auto
  asr: null
  grace_s: 0.3
  max_lag_s: 2.0
  max_episode_seconds: 600
  max_audio_seconds: 2.0
  max_messages_per_second: 20
  max_saves: 20
size:
  name: tiny
  dtype: float32
  models:
    speech_llm:
      model_type: llama
      seed: 1
      vocab_size: 2048
      hidden_size: 64
      intermediate_size: 160
      num_hidden_layers: 2
      num_attention_heads: 4
      num_key_value_heads: 2
      head_dim: 16
      max_position_embeddings: 131072
      rope_parameters:
        rope_type: llama3
        rope_theta: 500000.0
        factor: 8.0
        low_freq_factor: 1.0
        high_freq_factor: 4.0
        original_max_position_embeddings: 8192
      rms_norm_eps: 1.0e-05
      tie_word_embeddings: false
    univla_libero:
      model_type: emu3_text_model
      attention_dropout: 0.0
      seed: 2
      vocab_size: 4096
      pad_token_id: 4095
      bos_token_id: 1
      eos_token_id: 2
      hidden_size: 96
      intermediate_size: 256
      num_hidden_layers: 2
      num_attention_heads: 4
      num_key_value_heads: 2
      head_dim: 16
      max_position_embeddings: 9216
      rope_parameters:
        rope_type: default
        rope_theta: 1000000.0
      rms_norm_eps: 1.0e-05
      tie_word_embeddings: false
    univla_calvin:
      model_type: emu3_text_model
      attention_dropout: 0.0
      seed: 3
      vocab_size: 4096
      pad_token_id: 4095
      bos_token_id: 1
      eos_token_id: 2
      hidden_size: 96
      intermediate_size: 256
      num_hidden_layers: 2
      num_attention_heads: 4
      num_key_value_heads: 2
      head_dim: 16
      max_position_embeddings: 9216
      rope_parameters:
        rope_type: default
        rope_theta: 1000000.0
      rms_norm_eps: 1.0e-05
      tie_word_embeddings: false
  encoder_presets:
    mamba_streaming: tiny
    causal_transformer: tiny
  lora_rank: 8
  text_tokenizer:
    _plugin_: default_text
  image_tokenizer:
    _plugin_: default_vqvae
  action_tokenizer:
    _plugin_: default_fast
  vocab:
    image_offset: 1024
    fast_last_id: null
layout:
  name: ellsa_1s
  block_seconds: 1.0
  mode: default
  variant: two
  prompt: true
  segments:
  - name: speech_in
    modality: speech
    io: input
    budget: 5
    history: null
    fill: empty
  - name: image_front
    modality: image
    io: input
    budget: 625
    history: 2
    fill: empty
    active_in:
    - default
  - name: image_wrist
    modality: image
    io: input
    budget: 625
    history: 2
    fill: empty
    active_in:
    - default
  - name: text_out
    modality: text
    io: output
    budget: 8
    history: null
    fill: silence
  - name: action_out
    modality: action
    io: output
    budget: 10
    history: 2
    fill: dummy_action
    fill_value:
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - -1.0
    active_in:
    - default
env:
  _plugin_: tabletop
  suite: spatial
  task: 0
  image_size: 128
