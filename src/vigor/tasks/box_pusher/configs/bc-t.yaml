# BC(T) on the Box Pusher: the paper's settings (appendix B.3, Table 6).
# Training length is bc.epochs (passes over the demonstrations); `iterations` is not used by this method.
bc:
  layers: 3
  width: 128
  num_components: 1
  train_mixture_weights: false
  learning_rate: 3.0e-4
  batch_size: 4
  entropy_weight: 1.0e-3
  epochs: 30000
  patience: 0
evaluation:
  samples_per_component: 5  # paper Table 1; every sample is simulated
  every: 1
