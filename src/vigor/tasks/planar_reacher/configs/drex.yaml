# EM+D-REX on the Planar Reacher: the paper's settings (Table 3).
# The original ran 31 recorded iterations x 10 policy updates = 310 updates.
iterations: 310
descriptor: geometric
policy:
  num_components: 5
  samples_per_component: 512
  kl_bound: 0.2
drex:
  em_components: 3
  base_noise: 0.3
  noise_levels: 5
  max_noise_multiplier: 5.0
  num_samples: 8192
  reward_alpha: 100.0
# the D-REX reward networks (loss: the pairwise ranking loss on the summed logit, whatever `loss` says)
discriminator:
  architecture: cnn
  num_discriminators: 5
  layers: 2
  channels: 64
  kernel_size: 5
  dropout: 0.2
  batch_norm: true
  loss: trajectory
  learning_rate: 3.0e-5
  batch_size: 128
  max_epochs: 1000
  patience: 50
  warmup: 10
  validation_split: 0.1
evaluation:
  samples_per_component: 100
  every: 1
