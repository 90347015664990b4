# VIGOR on the Panda Reacher: the paper's settings (Table 1, Table 2).
iterations: 301
descriptor: geometric
policy:
  num_components: 5
  samples_per_component: 1536
  kl_bound: 0.2
discriminator:
  architecture: cnn
  num_discriminators: 5
  layers: 3
  channels: 64
  kernel_size: 7
  dropout: 0.2
  loss: stepwise
  learning_rate: 3.0e-4
  batch_size: 64
  max_epochs: 50
  patience: 10
  warmup: 10
  validation_split: 0.1
  chunk_size: 1024  # samples per reward-pass chunk: fastest at the Panda network size (BENCHMARKS.md)
evaluation:
  samples_per_component: 100
  every: 1
