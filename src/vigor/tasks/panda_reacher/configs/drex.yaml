# EM+D-REX on the Panda Reacher: the paper's settings (Table 3).
# The original ran 31 recorded iterations x 10 policy updates = 310 updates.
iterations: 310
descriptor: geometric
policy:
  num_components: 5
  samples_per_component: 1536
  kl_bound: 0.2
drex:
  em_components: 1
  base_noise: 0.3
  noise_levels: 10
  max_noise_multiplier: 10.0
  num_samples: 16384
  reward_alpha: 1000.0
# the D-REX reward networks (loss: the pairwise ranking loss on the summed logit, whatever `loss` says)
discriminator:
  architecture: cnn
  num_discriminators: 5
  layers: 2
  channels: 64
  kernel_size: 7
  dropout: 0.2
  batch_norm: true
  loss: trajectory
  learning_rate: 3.0e-5
  batch_size: 128
  max_epochs: 1000
  patience: 50
  warmup: 10
  validation_split: 0.1
  training_precision: auto  # bfloat16 mixed precision on CPUs with AMX or AVX-512 bfloat16 (AMX: 7.1 s per epoch, float32 13.3 s; BENCHMARKS.md)
evaluation:
  samples_per_component: 100
  every: 1
