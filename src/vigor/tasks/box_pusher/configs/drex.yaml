# EM+D-REX on the Box Pusher: the paper's settings (Table 3). The policy phase uses the VIGOR Box Pusher
# settings (box-pusher_vigor.yaml): 160 samples per component for the 120-coefficient surrogate.
iterations: 200
descriptor: geometric
policy:
  num_components: 5
  samples_per_component: 160
  kl_bound: 0.2
  init_mean_std: 1.0  # parameters are in 0.1 m relative to the box start
  init_covariance: 1.0
drex:
  em_components: 1
  base_noise: 0.3
  noise_levels: 5
  max_noise_multiplier: 2.0
  num_samples: 16384
  reward_alpha: 1000.0
# the D-REX reward networks (loss: the pairwise ranking loss on the summed logit, whatever `loss` says)
discriminator:
  architecture: cnn
  num_discriminators: 5
  layers: 4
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
  training_precision: auto  # bfloat16 mixed precision on CPUs with AMX or AVX-512 bfloat16 (BENCHMARKS.md)
evaluation:
  samples_per_component: 5  # paper Table 1; every sample is simulated
  every: 10
