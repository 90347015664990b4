# VIGOR on the Planar Reacher: the paper's settings (Table 1, Table 2).
iterations: 301
descriptor: geometric
policy:
  num_components: 5
  samples_per_component: 512
  kl_bound: 0.2
discriminator:
  architecture: cnn
  num_discriminators: 5
  layers: 2
  channels: 32
  kernel_size: 5
  dropout: 0.2
  loss: stepwise
  learning_rate: 3.0e-4
  batch_size: 64
  max_epochs: 50
  patience: 10
  warmup: 10
  validation_split: 0.1
evaluation:
  samples_per_component: 100
  every: 1
