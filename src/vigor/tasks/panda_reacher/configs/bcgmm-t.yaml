# BC-GMM(T) on the Panda Reacher: the paper's settings
# (appendix B.3, Table 7).
# Training length is bc.epochs (passes over the demonstrations); `iterations` is not used by this method.
bc:
  layers: 3
  width: 64
  num_components: 5
  train_mixture_weights: false
  learning_rate: 3.0e-4
  batch_size: 4
  entropy_weight: 1.0e-3
  epochs: 30000
  patience: 0
evaluation:
  samples_per_component: 100
  every: 1
