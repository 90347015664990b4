# VIGOR on the Box Pusher: the paper's settings (Table 1, Table 2); see vigor.tasks.box_pusher.task.
# train success converges (1.00) by iteration 100-110; later iterations do not pay on the test contexts
# (BENCHMARKS.md, two seeds: mean test success 0.83 at iteration 100, 0.75 at 199)
iterations: 100
descriptor: geometric
policy:
  num_components: 5
  # full-rank quadratic surrogate over 14 parameters: 105 + 14 + 1 = 120 coefficients
  samples_per_component: 160
  kl_bound: 0.2
  init_mean_std: 1.0  # parameters are in 0.1 m relative to the box start: knots within ~10 cm of the box
  init_covariance: 1.0
discriminator:
  architecture: cnn
  num_discriminators: 5
  layers: 4
  channels: 128
  kernel_size: 7
  dropout: 0.2
  loss: stepwise
  learning_rate: 3.0e-4
  batch_size: 64
  # warm-started on 18 experts + 24 fresh negatives a step: 20 epochs (about 14 run) take half the training
  # time of 50 and learned about as fast (BENCHMARKS.md); there is no original Box Pusher code to follow
  max_epochs: 20
  patience: 5
  warmup: 4
  validation_split: 0.1
  training_precision: auto  # bfloat16 mixed precision on CPUs with AMX or AVX-512 bfloat16 (speed: BENCHMARKS.md)
evaluation:
  samples_per_component: 5  # paper Table 1; every sample is simulated (78.8 episodes/s, one thread of the AMX Xeon: BENCHMARKS.md)
  every: 10
